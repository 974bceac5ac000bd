"""apps.make_reduced_tasks: --help writes nothing, --shipped gives the shipped CSVs (to the last
digit that floating point on another CPU may change),
a new task from a profile is a valid task that runs, and bad input is one line, exit 2, and
nothing written."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from apps import make_reduced_tasks
from station.iteration_runner import IterationRunner
from station.reduced_station import build_reduced_station
from station.tasks import TASKS_DIR, ErrorSources, load_task

REPO = Path(__file__).resolve().parent.parent
SHIPPED = ("press_auto_reset", "twist_gear_knob", "press_estop", "reset_estop")
SHIPPED_CSVS = {f"{name}_{kind}.csv" for name in SHIPPED for kind in ("profile", "reference")}
SPRING_N_PER_M = 1000.0
STROKE = ["0,0", "0.2,0", "0.9,0.003", "1.2,0.003", "1.9,0", "2.0,0"]


def run_module(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "apps.make_reduced_tasks", *argv],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )


def snapshot(directory: Path) -> dict[str, tuple[int, bytes]]:
    return {
        p.name: (p.stat().st_mtime_ns, p.read_bytes()) for p in directory.iterdir() if p.is_file()
    }


def assert_same_table(data: bytes, shipped: Path) -> None:
    """`data` is the CSV `shipped` holds: the same header and shape, every value within 1e-9 of its
    column's largest (the references' integration rounds differently on another CPU's
    instructions, in the 9th significant digit)."""
    text, expected = data.decode(), shipped.read_text()
    assert text.splitlines()[0] == expected.splitlines()[0], shipped.name
    got = np.loadtxt(text.splitlines(), delimiter=",", skiprows=1)
    want = np.loadtxt(expected.splitlines(), delimiter=",", skiprows=1)
    assert got.shape == want.shape, shipped.name
    off = np.abs(got - want) / np.max(np.abs(want), axis=0)
    assert np.all(off <= 1e-9), (shipped.name, float(np.max(off)))


def usage_error(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    """main(argv)'s stderr, which must be one line, exit code 2."""
    with pytest.raises(SystemExit) as exit_info:
        make_reduced_tasks.main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("make_reduced_tasks: error: "), err
    return err


def error_sources(e: ErrorSources) -> tuple[float, float, int, float, float, str]:
    return (e.lag_time_constant_s, e.force_noise_fraction_of_peak, e.noise_seed,
            e.initial_offset, e.stiffness_mismatch, e.force_sign)  # fmt: skip


@pytest.fixture
def spring_profile(tmp_path: Path) -> Path:
    """A linear spring F(x) = 1000 x over 0..5 mm (no kink, so the filtered f follows it)."""
    path = tmp_path / "spring.csv"
    x = np.linspace(0.0, 5e-3, 11)
    np.savetxt(path, np.column_stack([x, SPRING_N_PER_M * x]), delimiter=",",
               header="position,force", comments="")  # fmt: skip
    return path


def new_task_argv(profile: Path, out: Path, *extra: str) -> list[str]:
    return ["--profile", str(profile), "--name", "spring", "--out", str(out),
            "--axis", "translation", "--stroke", *STROKE, *extra]  # fmt: skip


def test_help_writes_nothing() -> None:
    before = snapshot(TASKS_DIR)
    result = run_module("--help")
    assert result.returncode == 0 and result.stderr == ""
    assert "--shipped" in result.stdout and "--profile" in result.stdout
    assert snapshot(TASKS_DIR) == before


def test_shipped_output_in_memory_is_the_shipped_csvs() -> None:
    files = make_reduced_tasks.shipped_task_files()
    assert set(files) == SHIPPED_CSVS
    for name, data in files.items():
        assert_same_table(data, TASKS_DIR / name)


def test_shipped_into_a_directory_gives_the_shipped_bytes(tmp_path: Path) -> None:
    result = run_module("--shipped", "--out", str(tmp_path / "tasks"))
    assert result.returncode == 0, result.stderr
    written = {p.name for p in (tmp_path / "tasks").iterdir()}
    assert written == SHIPPED_CSVS  # no temporary file left behind
    for name in SHIPPED_CSVS:
        assert_same_table((tmp_path / "tasks" / name).read_bytes(), TASKS_DIR / name)


def test_shipped_refuses_existing_files_without_overwrite(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "press_estop_profile.csv").write_text("mine\n")
    err = usage_error(["--shipped", "--out", str(tmp_path)], capsys)
    assert "press_estop_profile.csv" in err and "--overwrite" in err
    assert [p.name for p in tmp_path.iterdir()] == ["press_estop_profile.csv"]
    assert (tmp_path / "press_estop_profile.csv").read_text() == "mine\n"
    assert make_reduced_tasks.main(["--shipped", "--out", str(tmp_path), "--overwrite"]) == 0
    assert_same_table((tmp_path / "press_estop_profile.csv").read_bytes(),
                      TASKS_DIR / "press_estop_profile.csv")  # fmt: skip


def test_new_task_loads_with_the_defaults(spring_profile: Path, tmp_path: Path) -> None:
    out = tmp_path / "new"
    assert make_reduced_tasks.main(new_task_argv(spring_profile, out)) == 0
    names = {"spring.yaml", "spring_reference.csv", "spring_profile.csv"}
    assert {p.name for p in out.iterdir()} == names
    task = load_task(out / "spring.yaml")
    assert task.name == "spring" and task.preset_name == "paper"
    assert (task.axis.kind, task.axis.position_unit, task.axis.force_unit) == (
        "translation", "m", "N")  # fmt: skip
    p = task.initial_parameters
    assert (p.m, p.b, p.k) == (1.0, 10.0, 1000.0)
    assert task.duration_s == 2.0 and task.control_period_s == 0.008
    assert task.paper_table2 == {}
    assert error_sources(task.errors) == (0.05, 0.001, 11, -2e-5, 0.002, "reaction")
    ideal = load_task(out / "spring.yaml", "ideal").errors
    assert error_sources(ideal) == (0.0, 0.0, 11, 0.0, 0.0, "reaction")
    np.testing.assert_allclose(task.profile, np.loadtxt(spring_profile, delimiter=",", skiprows=1))


def test_new_task_reference_follows_the_profile(spring_profile: Path, tmp_path: Path) -> None:
    """f = -F(x) (the reaction on the tool) within the recorded noise, along the stroke."""
    assert make_reduced_tasks.main(new_task_argv(spring_profile, tmp_path)) == 0
    task = load_task(tmp_path / "spring.yaml")
    t, _, x, f = task.reference_table.T
    peak = task.peak_force()
    assert peak == pytest.approx(SPRING_N_PER_M * 3e-3, rel=1e-2)
    residual = f + SPRING_N_PER_M * np.clip(x, 0.0, None)
    assert np.max(np.abs(residual)) < 5e-3 * peak
    assert 0.0 < np.std(residual) < 1e-3 * peak  # the noise is there, filtered
    assert np.interp(1.05, t, x) == pytest.approx(3e-3, rel=1e-3)
    assert np.all(np.abs(x[t <= 0.2]) < 1e-6) and np.all(np.abs(x[t >= 1.95]) < 1e-6)


def test_new_task_runs_on_the_reduced_station(spring_profile: Path, tmp_path: Path) -> None:
    assert make_reduced_tasks.main(new_task_argv(spring_profile, tmp_path)) == 0
    rig = build_reduced_station(load_task(tmp_path / "spring.yaml"), "admittance", 0.008)
    result = IterationRunner(rig).run(2)
    assert result.completed == 2 and not result.diverged
    for signal in ("position", "force"):
        assert np.all(np.isfinite(result.rmse[signal])) and min(result.rmse[signal]) > 0.0


def test_new_rotation_task_options(tmp_path: Path) -> None:
    profile = tmp_path / "detent.csv"
    profile.write_text("position,force\n-0.1,-0.5\n0,0\n0.4,0.2\n0.8,-0.2\n1.6,0\n1.7,0.5\n")
    argv = ["--profile", str(profile), "--name", "null", "--out", str(tmp_path / "out"),
            "--axis", "rotation", "--stroke", "0,0", "0.2,0", "1.7,1.5", "3,1.5",
            "--duration", "2.5", "--control-period", "0.004",
            "--initial-mbk", "0.2", "0.3", "0.4"]  # fmt: skip
    assert make_reduced_tasks.main(argv) == 0
    task = load_task(tmp_path / "out" / "null.yaml")
    assert task.name == "null"  # quoted in the YAML: not read as a null
    assert (task.axis.kind, task.axis.position_unit, task.axis.force_unit) == (
        "rotation", "rad", "N*m")  # fmt: skip
    p = task.initial_parameters
    assert (p.m, p.b, p.k) == (0.2, 0.3, 0.4)
    assert task.duration_s == 2.5 and task.control_period_s == 0.004
    assert task.errors.initial_offset == -2e-3
    assert task.reference_table[-1, 0] == pytest.approx(3.0)


def test_rotation_defaults(tmp_path: Path) -> None:
    profile = tmp_path / "p.csv"
    profile.write_text("position,force\n0,0\n1,0.1\n")
    argv = ["--profile", str(profile), "--name", "turn", "--out", str(tmp_path),
            "--axis", "rotation", "--stroke", "0,0", "1,1"]  # fmt: skip
    assert make_reduced_tasks.main(argv) == 0
    p = load_task(tmp_path / "turn.yaml").initial_parameters
    assert (p.m, p.b, p.k) == (0.1, 0.1, 0.1)


def test_stroke_holds_its_last_position() -> None:
    """A stroke ending at a non-zero position ends there (also at a last sample time that the
    1 kHz grid puts a rounding error past the last way-point, as 0.7 s)."""
    profile = np.array([[0.0, 0.0], [1e-2, 10.0]])
    table = make_reduced_tasks.demonstration([(0.0, 0.0), (0.7, 2e-3)], profile, seed=0)
    assert table[-1, 0] == pytest.approx(0.7)
    assert table[-1, 2] == pytest.approx(2e-3, rel=1e-3)


def test_new_task_refuses_to_overwrite(
    spring_profile: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "new"
    assert make_reduced_tasks.main(new_task_argv(spring_profile, out)) == 0
    before = snapshot(out)
    err = usage_error(new_task_argv(spring_profile, out), capsys)
    assert "spring.yaml" in err and "--overwrite" in err
    assert snapshot(out) == before
    argv = new_task_argv(spring_profile, out, "--overwrite", "--duration", "1.5")
    assert make_reduced_tasks.main(argv) == 0
    assert load_task(out / "spring.yaml").duration_s == 1.5
    assert set(snapshot(out)) == set(before)


def test_a_failed_write_leaves_the_old_files(
    spring_profile: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    assert make_reduced_tasks.main(new_task_argv(spring_profile, tmp_path / "new")) == 0
    before = snapshot(tmp_path / "new")
    capsys.readouterr()

    def disk_full(fd: int) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(make_reduced_tasks.os, "fsync", disk_full)
    argv = new_task_argv(spring_profile, tmp_path / "new", "--overwrite", "--duration", "1")
    assert make_reduced_tasks.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "No space left on device" in err
    assert snapshot(tmp_path / "new") == before  # and no temporary file left


@pytest.mark.parametrize(
    ("change", "named"),
    [
        ({"--profile": "missing.csv"}, "--profile"),
        ({"--name": "my task"}, "--name"),
        ({"--name": "../up"}, "--name"),
        ({"--stroke": ["0,0"]}, "--stroke"),
        ({"--stroke": ["0,0", "1,0.001", "0.5,0"]}, "--stroke"),
        ({"--stroke": ["0,0", "1,0.001", "1,0"]}, "--stroke"),
        ({"--stroke": ["0.1,0", "1,0.001"]}, "--stroke"),
        ({"--stroke": ["0,0", "1,0.006"]}, "--stroke"),
        ({"--stroke": ["0,-0.001", "1,0.001"]}, "--stroke"),
        ({"--stroke": ["0,0", "1.0005,0.001"]}, "--stroke"),
        ({"--stroke": ["0,0", "1;0.001"]}, "--stroke"),
        ({"--axis": "linear"}, "--axis"),
        ({"--duration": "3"}, "--duration"),
        ({"--initial-mbk": ["0", "1", "1"]}, "--initial-mbk"),
        ({"--control-period": "-1"}, "--control-period"),
    ],
)
def test_bad_new_task_input_is_one_line_and_writes_nothing(
    spring_profile: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    change: dict[str, str | list[str]],
    named: str,
) -> None:
    options: dict[str, str | list[str]] = {
        "--profile": str(spring_profile), "--name": "spring", "--axis": "translation",
        "--stroke": STROKE,
    }  # fmt: skip
    options.update(change)
    if options["--profile"] == "missing.csv":
        options["--profile"] = str(tmp_path / "missing.csv")
    argv = ["--out", str(tmp_path / "out")]
    for flag, value in options.items():
        argv += [flag, *([value] if isinstance(value, str) else value)]
    assert named in usage_error(argv, capsys)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("position;force\n0;0\n1;1\n", "profile"),
        ("position,force\n0,0\n", "needs >= 2 rows"),
        ("position,force\n0,0\n1,nan\n", "force"),
        ("position,force\n0,0\n0,1\n", "strictly increasing"),
        ("x,f\n0,0\n1,1\n", "expected columns position, force"),
    ],
)
def test_bad_profile_csv_names_the_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, problem: str
) -> None:
    profile = tmp_path / "bad.csv"
    profile.write_text(text)
    err = usage_error(new_task_argv(profile, tmp_path / "out"), capsys)
    assert f"--profile: {profile}" in err and problem in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    "argv",
    [
        [],
        ["--shipped"],
        ["--shipped", "--out", "OUT", "--name", "x"],
        ["--shipped", "--profile", "p.csv", "--out", "OUT"],
        ["--profile", "p.csv", "--out", "OUT"],
    ],
)
def test_bad_command_lines_are_one_line_through_the_module(tmp_path: Path, argv: list[str]) -> None:
    before = snapshot(TASKS_DIR)
    result = run_module(*[str(tmp_path / "out") if a == "OUT" else a for a in argv])
    assert result.returncode == 2 and result.stdout == ""
    assert result.stderr.count("\n") == 1 and "Traceback" not in result.stderr, result.stderr
    assert not (tmp_path / "out").exists()
    assert snapshot(TASKS_DIR) == before
