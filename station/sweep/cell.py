"""One sweep cell run to its directory, wherever it runs (this process or a Dask worker).

A cell's run directory, `RUNS/<digest>/`, holds `metrics.csv` (the apps' per-iteration record)
and `result.json` (the cell's axes, its RMSE curves and outcome, the learner's report). It is
written into a temporary directory and renamed into place whole, so a directory that exists is a
finished run: a worker that dies half-way leaves nothing a resumed sweep would take for a result.
A run that raises leaves `RUNS/<digest>.error.json` (its error) instead, which a resumed sweep
runs again.
"""

from __future__ import annotations

import json
import logging
import math
import os
import shutil
import socket
import time
import traceback
from pathlib import Path

import numpy as np

from station.experiment import JobResult, run_job
from station.files import replace_atomically
from station.metrics import SIGNALS, json_safe
from station.report import final_rmse, write_metrics_csv
from station.sweep.spec import Cell

RESULT = "result.json"


def run_dir(runs: Path, cell: Cell) -> Path:
    return runs / cell.digest


def error_path(runs: Path, cell: Cell) -> Path:
    return runs / f"{cell.digest}.error.json"


def finished(runs: Path, cell: Cell) -> dict | None:
    """The cell's result if its run directory is complete, else None."""
    path = run_dir(runs, cell) / RESULT
    return json.loads(path.read_text()) if path.is_file() else None


def outcome(result: JobResult) -> dict:
    """What a run's row records of it, beside its axes and curves."""
    final = final_rmse(result)
    first = {s: result.rmse[s][0] if result.rmse[s] else math.nan for s in SIGNALS}
    ratios = [
        float(np.nanmax(result.rmse[s])) / first[s]
        for s in SIGNALS
        if np.isfinite(result.rmse[s]).any() and first[s] > 0
    ]
    return {
        **{f"final_rmse_{s}": final[s] for s in SIGNALS},
        **{f"first_rmse_{s}": first[s] for s in SIGNALS},
        "worst_trial_over_first": max(ratios, default=math.nan),
        "diverged": result.diverged,
        "aborted": len(result.aborted),
        # Station runs: iterations that operated the switch (None: no switch events, reduced).
        "switch_operations": sum(1 for events in result.switch_events if events)
        if result.switch_events
        else None,
        "wall_s": result.wall_s,
    }


def run_cell(cell: Cell, runs: Path) -> dict:
    """Run the cell unless it is finished already, and write its run directory; its result
    (`result.json`'s content). An error is recorded beside the run directories and raised."""
    runs = Path(runs)
    runs.mkdir(parents=True, exist_ok=True)
    done = finished(runs, cell)
    if done is not None:
        return done
    staging = runs / f".{cell.digest}.{os.getpid()}.tmp"
    shutil.rmtree(staging, ignore_errors=True)
    try:
        started = time.perf_counter()
        result = run_job(cell.job)
        staging.mkdir(parents=True)
        write_metrics_csv(result, [], staging / "metrics.csv")
        record = {
            "digest": cell.digest,
            **cell.axes(),
            **outcome(result),
            "rmse": result.rmse,
            "learner": result.learner,
            "run_s": time.perf_counter() - started,
            "ran_on": {"host": socket.gethostname(), "pid": os.getpid()},
        }
        text = json.dumps(json_safe(record), indent=1, allow_nan=False)
        (staging / RESULT).write_text(text)
        target = run_dir(runs, cell)
        if target.exists():  # another worker finished the same cell meanwhile: same inputs
            shutil.rmtree(staging)
        else:
            staging.rename(target)
        error_path(runs, cell).unlink(missing_ok=True)
        return json.loads((target / RESULT).read_text())
    except BaseException as error:
        shutil.rmtree(staging, ignore_errors=True)
        if isinstance(error, Exception):
            record = {"digest": cell.digest, **cell.axes(), "error": _first_line(error),
                      "traceback": traceback.format_exc()}  # fmt: skip
            replace_atomically(error_path(runs, cell), json.dumps(record, indent=1).encode())
        raise


def _first_line(error: BaseException) -> str:
    text = str(error).strip()
    return f"{type(error).__name__}: {text.splitlines()[0] if text else ''}"


def local_cluster(workers: int, dashboard_address: str | None = None):
    """A Dask LocalCluster on 127.0.0.1 for sweeps: `workers` processes of one thread each (a
    run holds the GIL for its whole episode), without the workers' statistical profiler (it
    samples the running thread's stack every 10 ms, which a run pays for in its GIL), and with
    the cluster's own logs silenced but for the critical: a run's error is recorded with it, and
    the workers' heartbeats to a scheduler that has just shut down are no news."""
    import dask
    import distributed

    with dask.config.set({"distributed.worker.profile.enabled": False}):
        return distributed.LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
            dashboard_address=dashboard_address, silence_logs=logging.CRITICAL,
        )  # fmt: skip
