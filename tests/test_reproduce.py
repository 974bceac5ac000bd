"""A short end-to-end reproduction: the files, the summary schema, the table layout."""

import json
import time

from apps.reproduce import main


def test_short_reproduction_writes_table_figures_and_summary(tmp_path):
    tasks = ["press_auto_reset", "reset_estop"]
    methods = ["admittance", "cfdl_mfac", "ilc_mbk", "sg_ilc", "ff_ilc"]
    code = main(
        [
            "--tasks",
            *tasks,
            "--methods",
            *methods,
            "--iterations",
            "4",
            "--out",
            str(tmp_path),
            "--control-period",
            "0.05",
            "--workers",
            "2",
            "--quiet",
        ]
    )
    assert code == 0
    for name in ("table.md", "table.csv", "summary.json", *(f"{t}.png" for t in tasks)):
        assert (tmp_path / name).stat().st_size > 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["fidelity"] == "reduced"
    assert summary["iterations"] == 4 and summary["control_period"] == 0.05
    assert summary["jobs"] == {"finished": 10, "total": 10, "partial": False}
    assert set(summary["tasks"]) == set(tasks)
    for task in tasks:
        assert set(summary["tasks"][task]) == set(methods)
        for run in summary["tasks"][task].values():
            assert len(run["rmse"]["position"]) == len(run["rmse"]["force"]) == 4
            assert set(run["final"]) == set(run["mdr"]) == {"position", "force"}
            assert isinstance(run["diverged"], bool)
    assert set(summary["improvement"]) == set(methods)
    for gains in summary["improvement"].values():
        assert set(gains) == {"vs_admittance", "vs_cfdl_mfac"}
    assert summary["improvement"]["admittance"]["vs_admittance"] == 0.0
    assert set(summary["iterations_to_paper_level"]) == set(methods)
    table = (tmp_path / "table.md").read_text()
    assert "paper ILC-MBK RMSE" in table and "98.21 %" in table and "SG-ILC (ours)" in table
    csv_rows = (tmp_path / "table.csv").read_text().strip().splitlines()
    assert len(csv_rows) == 1 + 2 * len(tasks)
    assert {"drake", "numpy", "scipy", "python"} <= set(summary["versions"])
    for task in tasks:
        for method in methods:
            rows = (tmp_path / "metrics" / f"{task}__{method}.csv").read_text().splitlines()
            assert rows[0].startswith("iteration,rmse_position,rmse_force") and len(rows) == 5


def test_a_ctrl_c_between_jobs_run_in_turn_keeps_the_finished_ones(tmp_path, monkeypatch, capsys):
    """One after the other (as on the robot), the jobs finished before a Ctrl-C are written and
    the exit code is 130; the jobs after it are named as not run."""
    import station.experiment as experiment

    real_run_job = experiment.run_job
    calls = []

    def interrupted_second(job, *args, **kwargs):
        calls.append(job.task)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real_run_job(job, *args, **kwargs)

    monkeypatch.setattr(experiment, "run_job", interrupted_second)
    argv = ["--tasks", "press_auto_reset", "reset_estop", "twist_gear_knob", "--methods",
            "admittance", "--iterations", "2", "--out", str(tmp_path), "--control-period", "0.05",
            "--workers", "1", "--quiet"]  # fmt: skip
    assert main(argv) == 130
    assert calls == ["press_auto_reset", "reset_estop"]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert list(summary["tasks"]) == ["press_auto_reset"]
    assert summary["jobs"] == {"finished": 1, "total": 3, "partial": True}  # says it is partial
    assert len(summary["tasks"]["press_auto_reset"]["admittance"]["rmse"]["position"]) == 2
    assert (tmp_path / "table.md").stat().st_size > 0
    err = capsys.readouterr().err
    assert "interrupted: 1 of 3 jobs finished and written, the rest not run" in err, err


def test_a_ctrl_c_in_the_worker_pool_keeps_the_jobs_finished_before_it(monkeypatch):
    """With workers, a Ctrl-C (here from the progress bar's update, in the parent as a
    terminal's SIGINT lands) returns the jobs finished before it and stops the pool's others."""
    import station.experiment as experiment

    class CtrlCOnceTheShortJobIsDone:
        """Interrupts two progress batches of the long job after the short job's last report
        (2 iterations: its only report), by when the short job's result is back."""

        def __init__(self, *args, **kwargs) -> None:
            self.since_short_done: int | None = None

        def update(self, n: int) -> None:
            if self.since_short_done is not None:
                self.since_short_done += n
                if self.since_short_done >= 2 * experiment.PROGRESS_BATCH:
                    raise KeyboardInterrupt
            elif n == 2:
                self.since_short_done = 0

        def close(self) -> None:
            pass

    monkeypatch.setattr(experiment, "tqdm", CtrlCOnceTheShortJobIsDone)
    short = experiment.Job("press_auto_reset", "admittance", 2, 0.05)
    endless = experiment.Job("reset_estop", "admittance", 10**6, 0.05)
    start = time.perf_counter()
    results = experiment.run_grid([endless, short], workers=2)
    assert [(r.task, len(r.rmse["position"])) for r in results] == [("press_auto_reset", 2)]
    assert time.perf_counter() - start < 120.0  # the endless job was stopped, not waited for


def test_a_station_reproduction_runs_its_jobs_in_worker_processes(tmp_path):
    # A station job carries its resolved Scenario (Drake's configs inside) to the workers.
    code = main(["--fidelity", "station", "--tasks", "press_auto_reset", "--methods",
                 "admittance", "sg_ilc_prior", "--iterations", "1", "--out", str(tmp_path),
                 "--workers", "2", "--quiet"])  # fmt: skip
    assert code == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["jobs"] == {"finished": 2, "total": 2, "partial": False}
