"""Sweep throughput on Dask: runs per minute with 1 and 2 local workers, reduced and station.

Each measurement starts a LocalCluster of N single-threaded worker processes, warms every worker
with one run (Drake's import and the first build are not throughput), then times a batch of cells
through `run_cell`, as apps.sweep submits them; the cluster's start-up is reported beside it.
Run: python -m benchmarks.sweep_bench [--reduced-cells 48] [--station-cells 12]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import distributed

from station.sweep.cell import local_cluster, run_cell
from station.sweep.spec import Cell, SweepSpec, expand

REDUCED = SweepSpec(
    fidelity="reduced", iterations=30, control_periods_s=[0.008], family="reduced",
    methods=["admittance", "cfdl_mfac", "sg_ilc", "sg_ilc_prior"], seeds=[0, 1, 2],
)  # fmt: skip
STATION = SweepSpec(
    fidelity="station", iterations=5, control_periods_s=[0.008], family="station",
    methods=["admittance", "sg_ilc_prior"], seeds=[0, 1, 2],
)  # fmt: skip


def throughput(cells: list[Cell], warm: list[Cell], workers: int) -> dict:
    start = time.perf_counter()
    with (
        local_cluster(workers) as cluster,
        distributed.Client(cluster) as client,
        tempfile.TemporaryDirectory() as scratch,
    ):  # fmt: skip
        startup = time.perf_counter() - start
        runs = Path(scratch)
        names = list(client.scheduler_info()["workers"])
        client.gather([client.submit(run_cell, c, runs / "warm", workers=[w], pure=False)
                       for c, w in zip(warm, names, strict=False)])  # fmt: skip
        start = time.perf_counter()
        client.gather([client.submit(run_cell, c, runs / "batch", pure=False) for c in cells])
        wall = time.perf_counter() - start
    return {"workers": workers, "runs": len(cells), "wall_s": wall, "startup_s": startup,
            "runs_per_minute": 60.0 * len(cells) / wall}  # fmt: skip


def serial(cells: list[Cell], warm: Cell) -> float:
    """The same runs one after the other in this process (no Dask), after one untimed warm-up
    run as the workers have: what a worker adds to a run."""
    with tempfile.TemporaryDirectory() as scratch:
        run_cell(warm, Path(scratch))
        start = time.perf_counter()
        for cell in cells:
            run_cell(cell, Path(scratch))
        return time.perf_counter() - start


def measure(spec: SweepSpec, count: int) -> dict:
    cells = expand(spec, Path(f"<benchmark {spec.fidelity}>"))
    batch, warm = cells[:count], cells[count : count + 2]
    alone = serial(batch, warm[0])
    one, two = throughput(batch, warm, 1), throughput(batch, warm, 2)
    return {"serial_in_process_s": alone, "one_worker": one, "two_workers": two,
            "speed_up": one["wall_s"] / two["wall_s"],
            "speed_up_over_serial": alone / two["wall_s"]}  # fmt: skip


def sweep_figures(reduced_cells: int = 48, station_cells: int = 12) -> dict:
    return {
        "reduced (30 iterations, Δt 0.008 s)": measure(REDUCED, reduced_cells),
        "station (5 iterations, Δt 0.008 s)": measure(STATION, station_cells),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reduced-cells", type=int, default=48)
    parser.add_argument("--station-cells", type=int, default=12)
    args = parser.parse_args()
    print(json.dumps(sweep_figures(args.reduced_cells, args.station_cells), indent=2))


if __name__ == "__main__":
    main()
