"""Task files: the shipped ones load; bad ones give a one-line error naming file and field."""

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from station.tasks import TASKS_DIR, TaskError, TaskFile, load_task, task_names
from station.yaml_errors import schema_problem

ROOT = Path(__file__).resolve().parent.parent
PAPER_TASKS = {"press_auto_reset", "twist_gear_knob", "press_estop", "reset_estop"}


def test_the_four_paper_tasks_load_with_real_error_sources():
    assert PAPER_TASKS <= set(task_names())
    for name in PAPER_TASKS:
        task = load_task(name)
        assert task.preset_name == "paper"
        assert task.errors.lag_time_constant_s == pytest.approx(0.05)
        assert task.errors.force_noise_fraction_of_peak == pytest.approx(0.001)
        assert task.errors.initial_offset != 0.0 and task.errors.stiffness_mismatch != 0.0
        reference = task.reference(0.008)
        assert reference.shape == (task.n_steps(0.008) + 1, 3)
        assert np.all(np.isfinite(reference))
        assert np.all(task.u0 > 0)


@pytest.fixture
def task_copy(tmp_path):
    for suffix in (".yaml", "_reference.csv", "_profile.csv"):
        shutil.copy(TASKS_DIR / f"press_auto_reset{suffix}", tmp_path)
    return tmp_path / "press_auto_reset.yaml"


def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new, 1))


@pytest.mark.parametrize(
    ("old", "new", "field"),
    [
        ("initial_parameters: {m: 12.0,", "initial_parameters: {m: 0.0,", "initial_parameters.m"),
        (
            "initial_parameters: {m: 12.0, b: 19.0,",
            "initial_parameters: {m: 12.0,",
            "initial_parameters.b",
        ),
        ("duration_s: 2.0", "duration_s: -1", "duration_s"),
        ("kind: translation", "kind: sideways", "axis.kind"),
        ("default_preset: paper", "default_preset: wild", "default_preset"),
        ("force_sign: reaction", "force_sign: up", "force_sign"),
        ("name: press_auto_reset\n", "", "name"),
        ("duration_s: 2.0", "duration_s: [2.0", "YAML syntax"),  # a syntax error: one line too
    ],
)
def test_bad_fields_name_the_field(task_copy, old, new, field):
    _edit(task_copy, old, new)
    with pytest.raises(TaskError) as error:
        load_task(task_copy)
    message = str(error.value)
    assert str(task_copy) in message and field in message
    assert "\n" not in message


def test_nan_in_profile_is_rejected(task_copy):
    profile = task_copy.parent / "press_auto_reset_profile.csv"
    lines = profile.read_text().splitlines()
    lines[3] = "0.001,nan"
    profile.write_text("\n".join(lines) + "\n")
    with pytest.raises(TaskError, match=r"_profile\.csv: force: row 4 is not a finite number"):
        load_task(task_copy)


def test_non_increasing_time_is_rejected(task_copy):
    reference = task_copy.parent / "press_auto_reset_reference.csv"
    lines = reference.read_text().splitlines()
    lines[5], lines[6] = lines[6], lines[5]
    reference.write_text("\n".join(lines) + "\n")
    with pytest.raises(TaskError, match=r"_reference\.csv: t_s: must be strictly increasing"):
        load_task(task_copy)


def test_unknown_yaml_field_and_missing_file(task_copy, tmp_path):
    _edit(task_copy, "duration_s: 2.0", "duration_s: 2.0\nspeed: 3")
    with pytest.raises(TaskError, match="speed: unknown field; accepted: name, description,"):
        load_task(task_copy)
    with pytest.raises(TaskError, match="known tasks"):
        load_task(tmp_path / "absent.yaml")


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        (
            "axis: {kind: translation,",
            "axis: {kinds: translation,",
            "axis.kinds: unknown field; accepted: kind, position_unit, force_unit",
        ),
        (  # a preset (a mapping of dataclasses) names its own key
            "    noise_seed: 11\n    initial_offset: -2.0e-5",
            "    noise_seed: 11\n    offset: -2.0e-5",
            "presets.paper.offset: unknown field; accepted: lag_time_constant_s,",
        ),
        (  # no space after a colon makes one key of the pair
            "initial_parameters: {m: 12.0,",
            "initial_parameters: {m:12.0,",
            "initial_parameters.m:12.0: unknown field; accepted: m, b, k; YAML needs a space",
        ),
        ("duration_s: 2.0", "duration_s: [2.0]", "duration_s: got [2.0], accepted a number"),
    ],
)
def test_a_bad_field_is_named_with_its_section_and_what_is_accepted(task_copy, old, new, message):
    _edit(task_copy, old, new)
    with pytest.raises(TaskError) as error:
        load_task(task_copy)
    assert str(error.value).startswith(f"{task_copy}: {message}"), str(error.value)
    assert "\n" not in str(error.value)


def test_the_shipped_task_files_fit_their_schema_as_the_error_walk_reads_it():
    for path in sorted(TASKS_DIR.glob("*.yaml")):
        assert schema_problem(TaskFile, path.read_text()) is None, path


def test_app_exits_2_with_one_line(task_copy, tmp_path):
    _edit(task_copy, "initial_parameters: {m: 12.0,", "initial_parameters: {m: -3,")
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "apps.reproduce",
            "--tasks",
            str(task_copy),
            "--iterations",
            "2",
            "--out",
            str(tmp_path / "out"),
            "--quiet",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 2
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and "initial_parameters.m" in lines[0] and "> 0" in lines[0]
    assert "Traceback" not in run.stderr
    assert not (tmp_path / "out").exists()


def test_app_rejects_unknown_method_in_one_line(tmp_path):
    run = subprocess.run(
        [sys.executable, "-m", "apps.reproduce", "--methods", "magic", "--out", str(tmp_path)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 2
    assert len(run.stderr.strip().splitlines()) == 1 and "magic" in run.stderr
