"""A user's mistake, through the apps as the command line runs them: one line naming the flag or
field and what is accepted, exit 2, and nothing written (no output directory, no shipped file
changed, no run lost)."""

import hashlib
import json
from pathlib import Path

import pytest

from apps import reproduce, run_task, tune_baselines
from apps.cli import run_main

REPO = Path(__file__).resolve().parents[1]
SHIPPED = ("models", "station/scenarios")


def _digest() -> str:
    """Every shipped file's path, size and modification time."""
    h = hashlib.sha256()
    for root in SHIPPED:
        for path in sorted((REPO / root).rglob("*")):
            if path.is_file():
                stat = path.stat()
                h.update(f"{path}:{stat.st_size}:{stat.st_mtime_ns}".encode())
    return h.hexdigest()


def _run(app, argv: list[str], capsys) -> tuple[int, str]:
    with pytest.raises(SystemExit) as raised:
        run_main(app.PROG, lambda: app.main(argv))
    return int(raised.value.code), capsys.readouterr().err


SCENARIO = "station/scenarios/press_auto_reset.yaml"
REPRODUCE = ["--tasks", "press_auto_reset", "--methods", "admittance", "--iterations", "1"]
CASES = [
    # (id, app, argv (OUT: the output directory), words the one line must hold)
    ("period-inf", reproduce, [*REPRODUCE, "--control-period", "inf"], ["--control-period",
     "finite"]),
    ("period-longer-than-the-trial", reproduce, [*REPRODUCE, "--control-period", "100"],
     ["--control-period", "0 ticks", "at most 0.2 s"]),
    ("period-one-tick", reproduce, [*REPRODUCE, "--control-period", "1.5"], ["1 ticks"]),
    ("period-too-fine-for-memory", reproduce,
     [*REPRODUCE[:2], "--methods", "ff_ilc", "--control-period", "0.0001"],
     ["20000 ticks", "at least 0.0004 s"]),
    ("period-nan", reproduce, [*REPRODUCE, "--control-period", "nan"], ["--control-period"]),
    ("period-negative", reproduce, [*REPRODUCE, "--control-period", "-1"], ["must be > 0"]),
    ("period-text", reproduce, [*REPRODUCE, "--control-period", "fast"], ["not a number"]),
    ("workers-zero", reproduce, [*REPRODUCE, "--workers", "0"], ["--workers", ">= 1"]),
    ("iterations-zero", reproduce, [*REPRODUCE[:4], "--iterations", "0"], ["--iterations"]),
    ("unknown-method", reproduce, ["--methods", "magic"], ["--methods", "magic", "accepted"]),
    ("unknown-task", reproduce, ["--tasks", "no_such_task", "--methods", "admittance"],
     ["no_such_task", "not found"]),
    ("unknown-preset", reproduce, [*REPRODUCE, "--preset", "moon"], ["presets", "moon"]),
    ("unknown-family", reproduce, [*REPRODUCE[:4], "--family", "moon"], ["moon"]),
    ("presets-on-the-station", reproduce, ["--fidelity", "station", "--presets", "paper"],
     ["--presets", "reduced"]),
    ("override-on-reduced", reproduce, [*REPRODUCE, "--override", "{a: 1}"], ["--override"]),
    ("hardware-on-reduced", reproduce, [*REPRODUCE, "--hardware"], ["--hardware"]),
    ("references-not-a-dir", reproduce,
     ["--fidelity", "station", "--references", "README.md"], ["--references"]),
    ("station-period-too-long", reproduce,
     ["--fidelity", "station", *REPRODUCE, "--control-period", "0.5"],
     ["control_period_s", "4 ticks"]),
    ("references-on-reduced", reproduce, [*REPRODUCE, "--references", "models"],
     ["--references", "--fidelity station"]),
    ("override-with-family", reproduce,
     ["--fidelity", "station", "--family", "station", "--override", "{a: 1}"],
     ["--override", "--family"]),
    ("run-period-too-fine", run_task,
     ["--scenario", SCENARIO, "--override",
      "{control_period_s: 0.0001, plant_config: {time_step: 0.0001},"
      " ft_sensor: {sample_period_s: 0.0001}}"],
     ["control_period_s", "20000 ticks"]),
    ("run-resume-with-a-scenario", run_task, ["--resume", "models", "--scenario", SCENARIO],
     ["--resume", "drop --scenario"]),
    ("run-period-override", run_task,
     ["--scenario", SCENARIO, "--override", "{control_period_s: 10}", "--iterations", "1"],
     ["control_period_s", "0 ticks"]),
    ("run-period-not-a-plant-step", run_task,
     ["--scenario", SCENARIO, "--override", "{control_period_s: 0.0075}"],
     ["control_period_s", "multiple of plant_config.time_step"]),
    ("run-unknown-field", run_task, ["--scenario", SCENARIO, "--override", "{speed: 3}"],
     ["speed"]),
    ("run-unknown-plant-field", run_task,
     ["--scenario", SCENARIO, "--override", "{plant_config: {timestep: 0.001}}"],
     ["plant_config.timestep", "unknown field", "time_step"]),
    ("run-sampled-plant-ports", run_task,
     ["--scenario", SCENARIO, "--override", "{plant_config: {use_sampled_output_ports: true}}"],
     ["plant_config.use_sampled_output_ports", "accepted false"]),
    ("run-visualization-over-lcm", run_task,
     ["--scenario", SCENARIO, "--override", "{visualization: {lcm_bus: other}}"],
     ["visualization.lcm_bus", "'default'"]),
    ("run-override-not-yaml", run_task, ["--scenario", SCENARIO, "--override", "{a: [1"],
     ["override"]),
    ("run-unknown-method", run_task, ["--scenario", SCENARIO, "--method", "magic"],
     ["--method", "magic", "accepted"]),
    ("run-unknown-scenario", run_task, ["--scenario", "no_such.yaml"], ["no_such.yaml"]),
    ("run-missing-reference", run_task,
     ["--scenario", SCENARIO, "--reference", "no_such.csv"], ["--reference", "not a file"]),
    ("run-iterations-zero", run_task, ["--scenario", SCENARIO, "--iterations", "0"],
     ["--iterations"]),
    ("run-resume-not-a-run", run_task, ["--resume", "models", "--iterations", "2"],
     ["--resume", "not a run directory"]),
    ("run-bad-switch-preset", run_task,
     ["--scenario", SCENARIO, "--override", "{switch_preset: glass}"], ["switch_preset"]),
    ("run-negative-noise", run_task,
     ["--scenario", SCENARIO, "--override", "{ft_sensor: {force_noise_std_N: -1}}"],
     ["force_noise_std_N", ">= 0"]),
    ("tune-period-too-long", tune_baselines, ["--control-period", "100", "--tasks",
     "press_auto_reset"], ["--control-period", "0 ticks"]),
    ("tune-unknown-task", tune_baselines, ["--tasks", "no_such_task"], ["no_such_task"]),
    ("tune-unknown-method", tune_baselines, ["--methods", "admittance"], ["--methods"]),
]  # fmt: skip


@pytest.mark.parametrize(
    ("app", "argv", "words"), [c[1:] for c in CASES], ids=[c[0] for c in CASES]
)
def test_a_bad_input_is_one_line_exit_2_and_writes_nothing(app, argv, words, tmp_path, capsys):
    out = tmp_path / "out"
    flags = [] if app is tune_baselines or "--resume" in argv else ["--out", str(out)]
    before = _digest()
    code, err = _run(app, [*argv, *flags], capsys)
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"{app.PROG}: error: "), err
    for word in words:
        assert word in lines[0], (word, lines[0])
    assert not out.exists() or not any(out.iterdir())
    assert _digest() == before


def _a_reproduction(out: Path) -> None:
    out.mkdir()
    (out / "summary.json").write_text(json.dumps({"kept": True}))


def test_reproduce_into_a_run_directory_is_refused_and_overwrite_clears_it(tmp_path, capsys):
    out = tmp_path / "out"
    _a_reproduction(out)
    argv = [*REPRODUCE, "--control-period", "0.05", "--out", str(out), "--quiet"]
    code, err = _run(reproduce, argv, capsys)
    assert code == 2 and "--out" in err and "--overwrite" in err
    assert json.loads((out / "summary.json").read_text()) == {"kept": True}
    (out / "stale_from_the_first_run.png").write_text("old")
    code, _ = _run(reproduce, [*argv, "--overwrite"], capsys)
    assert code == 0
    assert not (out / "stale_from_the_first_run.png").exists()
    assert "kept" not in json.loads((out / "summary.json").read_text())


def test_overwrite_never_clears_a_directory_that_holds_no_run(tmp_path, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "thesis.tex").write_text("years of work")
    argv = [*REPRODUCE, "--out", str(out), "--overwrite"]
    code, err = _run(reproduce, argv, capsys)
    assert code == 2 and "holds no run" in err
    assert (out / "thesis.tex").read_text() == "years of work"


def test_workers_are_capped_at_the_jobs_and_the_cores():
    from station.experiment import worker_count

    assert worker_count(100, 4) <= 4
    assert worker_count(100, 1) == 1
    assert worker_count(None, 3) >= 1


def test_a_client_killed_inside_ur_rtde_is_recorded_by_its_supervisor(tmp_path, capsys):
    """The child dies of SIGABRT (as ur_rtde's mutex assertion kills it) after its checkpoint of
    iteration 1: one line naming the signal and the iteration, exit 3, the record written and
    the checkpoint left as it was (the run resumes from it)."""
    import sys

    from apps.supervisor import supervise
    from station.checkpoint import CHECKPOINT_JSON, CLIENT_FAULT

    out = tmp_path / "run"
    out.mkdir()
    (out / CHECKPOINT_JSON).write_text(json.dumps({"iterations_completed": 1}))
    die = "import os, signal; os.kill(os.getpid(), signal.SIGABRT)"
    code = supervise([sys.executable, "-c", die], out, "run_task")
    err = capsys.readouterr().err
    assert code == 3
    assert err.count("\n") == 1 and "SIGABRT" in err and "iteration 2" in err, err
    record = json.loads((out / CLIENT_FAULT).read_text())
    assert record["signal"] == "SIGABRT" and record["iteration"] == 2
    assert json.loads((out / CHECKPOINT_JSON).read_text()) == {"iterations_completed": 1}
    # A child that ends on its own is passed through, and nothing is recorded.
    (out / CLIENT_FAULT).unlink()
    assert supervise([sys.executable, "-c", "raise SystemExit(3)"], out, "run_task") == 3
    assert not (out / CLIENT_FAULT).exists()


def test_a_period_that_does_not_divide_the_trial_says_what_it_runs(tmp_path, capsys):
    """The e-stop reset's reduced trial is 2.5 s; at 8 ms it runs 312 ticks (2.496 s, as its
    station reference): said in one note, and run."""
    argv = ["--tasks", "reset_estop", "--methods", "admittance", "--iterations", "1",
            "--control-period", "0.008", "--out", str(tmp_path / "out"), "--quiet"]  # fmt: skip
    code, err = _run(reproduce, argv, capsys)
    assert code == 0
    assert "reproduce: note: 0.008 s does not divide reset_estop's 2.5 s trial: it runs 312" in err


def test_every_shipped_task_runs_at_the_shipped_periods():
    from station.tasks import load_task, task_names, trial_ticks

    for name in task_names():
        task = load_task(name)
        for dt in (0.002, 0.008, 0.05):
            assert trial_ticks(task.duration_s, dt, "test") >= 10


@pytest.mark.parametrize("target", ["a directory", "an existing file"])
def test_record_reference_never_writes_over_a_file_or_into_a_directory(target, tmp_path, capsys):
    """Refused before anything is recorded: a directory is not a reference's path, and an
    existing reference is replaced only with --overwrite."""
    from apps import record_reference

    out = tmp_path / "ref"
    if target == "a directory":
        out.mkdir()
    else:
        out.write_text("t_s,v,x,f\n")
    argv = ["--scenario", SCENARIO, "--out", str(out), "--repeats", "1"]
    code, err = _run(record_reference, argv, capsys)
    assert code == 2 and err.count("\n") == 1 and "--out" in err, err
    assert ("is a directory" if target == "a directory" else "--overwrite") in err, err
    assert out.is_dir() if target == "a directory" else out.read_text() == "t_s,v,x,f\n"
