"""Tests of the sweep (apps/sweep.py, station/sweep/): the spec, resumption, the table, and a
real Dask scheduler with two workers on 127.0.0.1, one of them killed mid-sweep."""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from station.sweep.cell import error_path, finished, run_cell
from station.sweep.spec import expand, load_spec
from station.sweep.table import table_rows

ROOT = Path(__file__).resolve().parents[1]
PYTHON = sys.executable
DASK = [PYTHON, "-m", "distributed.cli.dask_scheduler"]
WORKER = [PYTHON, "-m", "distributed.cli.dask_worker"]
SMALL = """
fidelity: reduced
iterations: {iterations}
control_periods_s: [0.05]
tasks: [press_auto_reset, press_estop]
methods: [admittance, cfdl_mfac, sg_ilc]
members: {{nominal: {{}}, lag_100ms: {{lag_time_constant_s: 0.1}}}}
seeds: [0, 1]
"""


def _spec(tmp_path: Path, iterations: int = 3, text: str | None = None) -> Path:
    path = tmp_path / "spec.yaml"
    path.write_text(text if text is not None else SMALL.format(iterations=iterations))
    return path


def _sweep(*args: str, timeout: float = 300.0) -> subprocess.CompletedProcess:
    return subprocess.run([PYTHON, "-m", "apps.sweep", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout)  # fmt: skip


def _curves(directory: Path) -> dict[str, dict]:
    return {
        p.parent.name: json.loads(p.read_text())["rmse"] for p in directory.glob("*/result.json")
    }


def _serial(spec: Path, runs: Path) -> dict[str, dict]:
    for cell in expand(load_spec(spec), spec):
        run_cell(cell, runs)
    return _curves(runs)


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("methods: [admittance, gradient]", "methods: unknown gradient"),
        ("fidelity: hybrid", "fidelity: got 'hybrid'"),
        ("seeds: [0, 1000]", "seeds: got [1000]"),
        ("iterations: 0", "iterations: got 0"),
        ("robots: [lag_7ms]\nfamily: reduced", "robots: unknown lag_7ms"),
        ("fidelity: station\nmembers: {slow: {lag_time_constant_s: 0.2}}", "members: reduced"),
        ("seeds: zero", "seeds"),
        ("wobble: 1", "wobble"),
    ],
)
def test_a_bad_spec_is_one_line_and_exit_2(tmp_path: Path, text: str, field: str) -> None:
    done = _sweep("--spec", str(_spec(tmp_path, text=text)), "--out", str(tmp_path / "out"))
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sweep: error: ") and field in lines[0], lines
    assert "Traceback" not in done.stderr


def test_a_scheduler_that_does_not_answer_is_one_line_and_exit_2(tmp_path: Path) -> None:
    address = f"tcp://127.0.0.1:{_free_port()}"  # nothing listens there
    done = _sweep("--spec", str(_spec(tmp_path)), "--out", str(tmp_path / "out"),
                  "--scheduler", address)  # fmt: skip
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"sweep: error: --scheduler {address}: ")


def test_an_out_that_holds_something_else_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("keep")
    done = _sweep("--spec", str(_spec(tmp_path)), "--out", str(out))
    assert done.returncode == 2 and "holds no sweep" in done.stderr
    assert (out / "notes.txt").read_text() == "keep"


def test_cells_are_the_grid_or_its_seeded_sample_and_known_by_their_inputs(
    tmp_path: Path,
) -> None:
    spec = _spec(tmp_path)
    cells = expand(load_spec(spec), spec)
    assert len(cells) == 2 * 3 * 2 * 2  # tasks x methods x robots x seeds
    assert len({c.digest for c in cells}) == len(cells)
    assert [c.digest for c in expand(load_spec(spec), spec)] == [c.digest for c in cells]
    # Another robot behind the same name is another cell; the seed reaches the plant.
    other = _spec(tmp_path, text=SMALL.format(iterations=3).replace("0.1}", "0.12}"))
    changed = {c.digest for c in expand(load_spec(other), other)}
    assert len(changed & {c.digest for c in cells}) == len(cells) // 2
    assert {c.job.resolved.errors.noise_seed for c in cells} == {0, 1}
    sampled = _spec(tmp_path, text=SMALL.format(iterations=3) + "sample: {count: 5, seed: 3}\n")
    picked = expand(load_spec(sampled), sampled)
    assert len(picked) == 5 and {c.digest for c in picked} <= {c.digest for c in cells}
    assert [c.digest for c in expand(load_spec(sampled), sampled)] == [c.digest for c in picked]


def test_a_failed_run_is_recorded_with_its_error_and_run_again_by_a_resume(
    tmp_path: Path,
) -> None:
    small = SMALL.format(iterations=2).replace("[press_auto_reset, press_estop]", "[press_estop]")
    spec = _spec(tmp_path, text=small)
    cell = expand(load_spec(spec), spec)[0]
    broken = dataclasses.replace(cell, job=dataclasses.replace(cell.job, method="none"))
    runs = tmp_path / "runs"
    with pytest.raises(Exception):  # noqa: B017 - whatever the run raises is recorded
        run_cell(broken, runs)
    record = json.loads(error_path(runs, broken).read_text())
    assert record["method"] == cell.method and record["error"]
    assert finished(runs, broken) is None and not list(runs.glob(".*.tmp"))
    rows = table_rows([], [record])
    assert rows[0]["status"] == "failed" and rows[0]["error"] == record["error"]
    result = run_cell(cell, runs)  # the same cell, runnable: the error record goes
    assert not error_path(runs, cell).exists() and finished(runs, cell) == result


def test_a_sweep_writes_its_table_and_a_resume_runs_only_what_is_missing(tmp_path: Path) -> None:
    spec, out = _spec(tmp_path), tmp_path / "out"
    done = _sweep("--spec", str(spec), "--out", str(out), "--workers", "2", "--quiet")
    assert done.returncode == 0, done.stderr
    table = pq.read_table(out / "results.parquet").to_pylist()
    assert len(table) == 24 and all(r["status"] == "ok" for r in table)
    for row in table:  # each method against the admittance of its own task, robot and seed
        if row["method"] == "admittance":
            assert row["vs_admittance"] == 0.0
        assert row["vs_admittance"] is not None and math.isfinite(row["vs_cfdl_mfac"])
    assert (out / "results.csv").read_text().count("\n") == 25
    assert "SG-ILC" in (out / "report.md").read_text() and (out / "learning_curves.png").is_file()
    before = _curves(out / "runs")
    for digest in list(before)[:3]:
        shutil.rmtree(out / "runs" / digest)
    again = _sweep("--spec", str(spec), "--out", str(out), "--workers", "2", "--quiet")
    assert again.returncode == 0, again.stderr
    assert "21 of 24 runs finished already (skipped)" in again.stderr
    assert _curves(out / "runs") == before


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _start(command: list[str]) -> subprocess.Popen:
    return subprocess.Popen(command, cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)  # fmt: skip


def test_a_dask_cluster_that_loses_a_worker_mid_sweep_loses_no_result(tmp_path: Path) -> None:
    """A real `dask scheduler` and two `dask worker`s on 127.0.0.1; one worker is killed once a
    few runs are in. Every run is present and equal, bit for bit, to the serial run's."""
    spec, out = _spec(tmp_path, iterations=12), tmp_path / "out"
    address = f"tcp://127.0.0.1:{_free_port()}"
    port = address.rsplit(":", 1)[1]
    scheduler = _start([*DASK, "--host", "127.0.0.1", "--port", port, "--no-dashboard"])
    workers = [
        _start([*WORKER, address, "--nthreads", "1", "--no-nanny", "--no-dashboard",
                "--host", "127.0.0.1", "--name", name])
        for name in ("doomed", "survivor")
    ]  # fmt: skip
    sweep = None
    try:
        sweep = subprocess.Popen(
            [PYTHON, "-m", "apps.sweep", "--spec", str(spec), "--out", str(out),
             "--scheduler", address, "--quiet"],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip

        def ran_on() -> set[int]:
            results = (out / "runs").glob("*/result.json")
            return {json.loads(p.read_text())["ran_on"]["pid"] for p in results}

        # The scheduler may hand the first runs to either worker: the doomed one is killed
        # once it has delivered at least one, so that it is lost with work done and to do.
        deadline = time.monotonic() + 240.0
        while workers[0].pid not in ran_on():
            assert sweep.poll() is None and time.monotonic() < deadline, "no runs came in"
            time.sleep(0.05)
        workers[0].send_signal(signal.SIGKILL)
        stdout, stderr = sweep.communicate(timeout=300.0)
        assert sweep.returncode == 0, stderr
        assert "24 of 24 runs finished, 0 failed" in stdout
        assert workers[1].pid in ran_on()  # the survivor finished what the lost one left
        assert len(list((out / "runs").glob("*/result.json"))) == 24
        assert not list((out / "runs").glob(".*"))  # nothing half-written is left behind
    finally:
        for process in [*workers, scheduler, *([sweep] if sweep else [])]:
            process.kill()
            process.wait()
    assert _curves(out / "runs") == _serial(spec, tmp_path / "serial")
