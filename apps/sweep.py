"""Run a sweep of learning runs on Dask: this machine's cores, or a cluster.

    python -m apps.sweep --spec SPEC.yaml --out DIR [--scheduler tcp://HOST:PORT | --workers N]

The spec (station/sweep/spec.py; shipped: sweeps/*.yaml) names the axes — tasks, methods,
robots, seeds, control periods — as a grid or a seeded sample; each cell is one run of one task
on a Dask worker, written to DIR/runs/<digest>/ (metrics.csv, result.json). By default a
LocalCluster of --workers processes (default: the cores) on 127.0.0.1; with --scheduler, an
existing cluster (`dask scheduler`, then `dask worker tcp://HOST:8786 --nthreads 1` on each
machine, with this package installed). The sweep is resumable: run it again into the same DIR
and only the cells not finished run (a cell is known by a digest of its resolved inputs). A run
that raises is retried once, then recorded with its error; a worker that dies loses no finished
run (each is on disk before it reports). At the end DIR/results.parquet and results.csv (one
row per run), DIR/report.md and the figures. Exit 0 when every cell finished, 1 when some
failed (listed in report.md), 2 for a bad spec or DIR, 130 on Ctrl-C (the finished runs kept).
Needs the `sweep` extra: pip install -e '.[sweep]'.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
from pathlib import Path

from tqdm import tqdm

from apps.cli import INTERRUPTED_EXIT, Parser, positive_int, require_writable_dir, run_main
from station.files import replace_atomically
from station.sweep.cell import error_path, finished, local_cluster, run_cell
from station.sweep.spec import Cell, expand, load_spec
from station.sweep.table import plot_bands, plot_curves, report, table_rows, write_table
from station.tasks import TaskError

PROG = "sweep"
MARKER = "sweep.json"
FAILED_EXIT = 1


def parse_args(argv: list[str] | None = None):
    parser = Parser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument("--spec", type=Path, required=True, help="sweep file (YAML)")
    parser.add_argument("--out", type=Path, required=True, help="sweep directory (resumable)")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--scheduler", default=None, help="tcp://HOST:PORT of a Dask scheduler")
    where.add_argument("--workers", type=positive_int, default=None,
                       help="local worker processes (default and at most: the cores)")  # fmt: skip
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    if args.out.is_dir() and any(args.out.iterdir()) and not (args.out / MARKER).is_file():
        parser.error(f"--out: {args.out} is not empty and holds no sweep ({MARKER})")
    require_writable_dir(parser, "--out", args.out)
    return args


def _import_dask():
    try:
        import distributed
        import pyarrow  # noqa: F401 - the table's writer, checked before any run
    except ImportError as error:
        raise TaskError(
            f"the sweep needs dask.distributed and pyarrow ({error.name} is missing); install"
            " the extra: pip install -e '.[sweep]'"
        ) from None
    return distributed


def _client(distributed, args, cells: int):
    """A client of the given scheduler, or of a LocalCluster of at most one process per core
    (threads_per_worker 1: each run holds the GIL) and per cell."""
    if args.scheduler:
        try:
            return distributed.Client(args.scheduler, timeout="10s"), None
        except OSError as error:
            raise TaskError(f"--scheduler {args.scheduler}: {error}") from None
    workers = max(1, min(args.workers or os.cpu_count() or 1, os.cpu_count() or 1, cells))
    cluster = local_cluster(workers, dashboard_address="127.0.0.1:0")
    return distributed.Client(cluster), cluster


def _run(distributed, args, pending: list[Cell], runs: Path) -> int:
    """Every pending cell on the cluster; how many failed (their errors are on disk)."""
    client, cluster = _client(distributed, args, len(pending))
    failed = 0
    try:
        sys.stderr.write(f"{PROG}: {len(pending)} runs on {client.scheduler.address}; dashboard"
                         f" {client.dashboard_link}\n")  # fmt: skip
        futures = {
            client.submit(run_cell, cell, runs.resolve(), key=f"cell-{cell.digest}",
                          retries=1, pure=False): cell
            for cell in pending
        }  # fmt: skip
        bar = tqdm(total=len(pending), unit="run", desc=PROG, disable=args.quiet)
        for future in distributed.as_completed(futures):
            if future.status == "error":
                failed += 1
                cell = futures[future]
                if not error_path(runs, cell).is_file():  # the worker died with it
                    record = {
                        "digest": cell.digest,
                        **cell.axes(),
                        "error": f"{type(future.exception()).__name__}: worker lost",
                    }
                    replace_atomically(error_path(runs, cell), json.dumps(record).encode())
            bar.update(1)
            bar.set_postfix(failed=failed)
        bar.close()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return failed


def _write_results(cells: list[Cell], runs: Path, out: Path, spec_path: Path) -> tuple[int, int]:
    for staging in runs.glob(".*.tmp"):  # a run a lost worker left half-written
        shutil.rmtree(staging, ignore_errors=True)
    results, failures = [], []
    for cell in cells:
        done = finished(runs, cell)
        if done is not None:
            results.append(done)
        elif error_path(runs, cell).is_file():
            failures.append(json.loads(error_path(runs, cell).read_text()))
    rows = table_rows(results, failures)
    write_table(rows, out)
    title = f"# Sweep {spec_path.name}: {len(cells)} runs"
    (out / "report.md").write_text(report(rows, title))
    if results:
        plot_bands(rows, out)
        plot_curves(results, out)
    return len(results), len(failures)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    spec = load_spec(args.spec)
    distributed = _import_dask()
    cells = expand(spec, args.spec)
    runs = args.out / "runs"
    runs.mkdir(parents=True, exist_ok=True)
    marker = {"spec": str(args.spec), "cells": [c.digest for c in cells]}
    replace_atomically(args.out / MARKER, json.dumps(marker, indent=1).encode())
    pending = [c for c in cells if finished(runs, c) is None]
    if len(pending) < len(cells):
        sys.stderr.write(f"{PROG}: {len(cells) - len(pending)} of {len(cells)} runs finished"
                         " already (skipped)\n")  # fmt: skip
    start = time.perf_counter()
    interrupted = False
    if pending:
        try:
            _run(distributed, args, pending, runs)
        except KeyboardInterrupt:
            interrupted = True
    done, failed = _write_results(cells, runs, args.out, args.spec)
    wall = time.perf_counter() - start
    print(f"wrote {args.out}/ (results.parquet, results.csv, report.md, figures): {done} of"
          f" {len(cells)} runs finished, {failed} failed, {wall:.1f} s")  # fmt: skip
    if interrupted:
        sys.stderr.write(f"{PROG}: interrupted: run it again to finish the sweep\n")
        return INTERRUPTED_EXIT
    if failed:
        sys.stderr.write(f"{PROG}: {failed} runs failed (their errors: {args.out}/report.md)\n")
        return FAILED_EXIT
    return 0


if __name__ == "__main__":
    run_main(PROG, lambda: main(sys.argv[1:]))
