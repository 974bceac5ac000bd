"""Sweeps: many learning runs over the axes of a spec, on Dask (apps/sweep.py).

spec.py expands a sweep file to its cells, cell.py runs one cell to its run directory (on any
worker), table.py turns the finished runs into the results table, the report and its figures.
"""
