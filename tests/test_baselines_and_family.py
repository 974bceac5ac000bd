"""The robots as data (families, the paper's sign), the tuned baselines, the robustness run."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from apps.reproduce import main as reproduce
from apps.tune_baselines import main as tune
from station.baselines import baselines_path, load_baselines, tuned_baseline
from station.families import load_family
from station.iteration_runner import IterationRunner
from station.metrics import PAPER_VS_ADMITTANCE
from station.reduced_station import build_reduced_station
from station.tasks import TASKS_DIR, TaskError, load_task
from station.tuning import reduced_admittance_cost, tune_admittance
from systems.reduced_plant import environment_force

ROOT = Path(__file__).resolve().parent.parent


def test_a_family_member_changes_the_robot_and_nothing_else():
    family = load_family("reduced")
    nominal = load_task("press_auto_reset")
    slow = load_task("press_auto_reset", "lag_250ms", family)
    assert slow.preset_name == "lag_250ms" and slow.base_preset == "paper"
    assert slow.errors.lag_time_constant_s == 0.25
    assert slow.errors.noise_seed == nominal.errors.noise_seed
    assert slow.plant_config(0.008).lag_time_constant_s == 0.25
    first = {
        name: IterationRunner(build_reduced_station(task, "admittance", 0.05)).run_episode(0)
        for name, task in (("nominal", nominal), ("slow", slow))
    }
    assert not np.allclose(first["nominal"].measured, first["slow"].measured)
    np.testing.assert_array_equal(first["nominal"].reference, first["slow"].reference)
    stop = load_task("press_estop", "hard_stop", family).plant_config(0.008)
    assert stop.hard_stop_stiffness > 0.0
    assert stop.hard_stop_position > load_task("press_estop").reference_table[:, 2].max()


def test_a_bad_family_or_member_is_one_line(tmp_path):
    bad = tmp_path / "f.yaml"
    bad.write_text("members: {x: {lag_time_constnt_s: 0.1}}\n")
    with pytest.raises(TaskError, match=r"f.yaml: members.x.lag_time_constnt_s: unknown field"):
        load_family(bad)
    bad.write_text("members: {x: {dead_time_ticks: 40}}\n")
    with pytest.raises(TaskError, match=r"members.x .*dead_time_ticks: got 40, accepted 0 to"):
        load_task("press_auto_reset", "x", load_family(bad))
    bad.write_text('scenario_overrides: {slow: "{}"}\nscenario_references: {fast: models}\n')
    with pytest.raises(TaskError, match=r"f.yaml: scenario_references: fast: not a member .*slow"):
        load_family(bad)
    bad.write_text('scenario_overrides: {slow: "{}"}\nscenario_references: {slow: no/dir}\n')
    with pytest.raises(TaskError, match=r"scenario_references: slow: no/dir is not a directory"):
        load_family(bad)
    with pytest.raises(TaskError, match="no preset 'lag_1s'.*lag_250ms"):
        load_task("press_auto_reset", "lag_1s", load_family("reduced"))
    with pytest.raises(TaskError, match="station.yaml: a station family"):
        tune(["--family", "station", "--quiet"])


@pytest.mark.parametrize("task_name", ["press_auto_reset", "twist_gear_knob"])
def test_the_paper_sign_flips_the_reference_with_the_environment(task_name):
    """Under either sign the demonstration's force is the environment's at its positions."""
    for preset in ("paper", "paper_sign"):
        task = load_task(task_name, preset)
        config = task.plant_config(0.008)
        reference = task.reference(0.008)
        model = np.array([environment_force(x, config) for x in reference[:, 1]])
        peak = np.max(np.abs(model))
        assert np.max(np.abs(reference[:, 2] - model)) < 0.1 * peak, preset
        assert np.sign(reference[np.argmax(np.abs(model)), 2]) == np.sign(
            model[np.argmax(np.abs(model))]
        )


def test_a_small_tuning_beats_table_i_on_its_own_seeds():
    task = load_task("press_auto_reset")
    tuned = tune_admittance(reduced_admittance_cost(task, 0.05), maxiter=3, popsize=4)
    assert tuned.cost < 0.5  # mean RMSE ratio to Table I on the tuning seeds
    assert tuned.m > 0 and tuned.b >= 0 and tuned.k >= 0


def _task_copy(tmp_path: Path, name: str = "press_auto_reset") -> Path:
    for suffix in (".yaml", "_reference.csv", "_profile.csv"):
        shutil.copy(TASKS_DIR / f"{name}{suffix}", tmp_path / f"{name}{suffix}")
    return tmp_path / f"{name}.yaml"


def test_tune_then_reproduce_with_the_tuned_baselines(tmp_path, capsys):
    """The tuned values go beside the task file given, and reproduce runs that file with them;
    an untuned robot is refused in one line with the command that tunes it."""
    path = _task_copy(tmp_path)
    shipped = [p for p in TASKS_DIR.rglob("*") if p.is_file() and "baselines" not in p.parts]
    before = {p: p.read_bytes() for p in shipped}
    argv = ["--tasks", str(path), "--control-period", "0.05", "--iterations", "3", "--quiet"]
    assert tune([*argv, "--presets", "paper", "lag_20ms", "--family", "reduced",
                 "--workers", "1"]) == 0  # fmt: skip
    assert before == {p: p.read_bytes() for p in shipped}
    for p in (TASKS_DIR / "baselines").glob("*.yaml"):  # no command of this test wrote there
        assert str(tmp_path) not in p.read_text()
    saved = load_baselines(baselines_path(load_task(path)))
    assert set(saved.admittance_tuned["0.05"]) == {"paper", "lag_20ms"}
    assert set(saved.cfdl_mfac_tuned["0.05"]) == {"paper"}  # a member keeps its preset's
    assert saved.commands and "tune_baselines" in saved.commands[0]
    out = tmp_path / "run"
    methods = ["admittance", "cfdl_mfac", "admittance_tuned", "cfdl_mfac_tuned", "sg_ilc"]
    code = reproduce(["--tasks", str(path), "--methods", *methods, "--iterations", "3",
                      "--control-period", "0.05", "--presets", "paper", "lag_20ms",
                      "--out", str(out), "--quiet", "--workers", "1"])  # fmt: skip
    assert code == 0
    summary = json.loads((out / "paper" / "summary.json").read_text())
    gains = summary["improvement"]["sg_ilc"]
    assert {"vs_admittance_tuned", "vs_cfdl_mfac_tuned"} <= set(gains)
    assert summary["improvement"]["admittance_tuned"]["vs_admittance"] > 0.3
    table = (out / "robustness.md").read_text()
    assert "Admittance, tuned on the robot" in table and "lag_20ms" in table
    rows = json.loads((out / "robustness.json").read_text())["rows"]
    assert {r["method"] for r in rows} == set(methods) and all(r["robots"] == 2 for r in rows)
    per_robot = table.split("## Per robot")[1]  # the learner's row per robot, from its summary
    lag = json.loads((out / "lag_20ms" / "summary.json").read_text())
    gain = lag["improvement"]["sg_ilc"]["vs_admittance_tuned"]
    row = next(line for line in per_robot.splitlines() if line.startswith("| lag_20ms |"))
    assert row.split(" | ")[2].startswith(f"{100.0 * gain:+.0f} % / ")
    # What any controller can reach on each robot (station/score_bound.py) beside the learner's:
    # at 20 Hz the button alone is out of the paper's reach on either robot, the more so with
    # the 20 ms servo, whose Table I force error is closer to the sensor's noise.
    bounds = json.loads((out / "robustness.json").read_text())["paper_level_bound_by_robot"]
    assert 0.0 < bounds["lag_20ms"] < bounds["paper"] < PAPER_VS_ADMITTANCE, bounds
    assert row.split(" | ")[1] == f"{100.0 * bounds['lag_20ms']:.1f} %"
    assert all(r["robots_within_reach"] == 0 for r in rows), rows
    assert "(0 of the 0 where any controller can reach it)" in table
    assert "sg_ilc: vs tuned adm." in per_robot and "cfdl_mfac:" not in per_robot
    assert "Table I held: worst÷first" in per_robot and "admittance:" not in per_robot
    untuned = subprocess.run(
        [sys.executable, "-m", "apps.reproduce", "--tasks", str(path), "--methods",
         "admittance_tuned", "--presets", "lag_10ms", "--iterations", "2", "--control-period",
         "0.05", "--out", str(tmp_path / "x"), "--quiet"],
        cwd=ROOT, capture_output=True, text=True,
    )  # fmt: skip
    assert untuned.returncode == 2, untuned.stderr
    assert untuned.stderr.count("\n") == 1 and "admittance_tuned.0.05.lag_10ms: not tuned" in (
        untuned.stderr
    )
    assert "python -m apps.tune_baselines" in untuned.stderr
    assert not (tmp_path / "x").exists()


def test_reproduce_runs_the_task_file_it_is_given(tmp_path):
    """A custom task file (here: other Table I gains) is what runs, not the shipped one."""
    path = _task_copy(tmp_path)
    path.write_text(path.read_text().replace("{m: 12.0, b: 19.0, k: 2784.0}", "{m: 6.0, b: 19.0,"
                                             " k: 5000.0}"))  # fmt: skip
    finals = {}
    for name, task in (("shipped", "press_auto_reset"), ("custom", str(path))):
        out = tmp_path / name
        argv = [
            "--tasks",
            task,
            "--methods",
            "admittance",
            "--iterations",
            "1",
            "--control-period",
            "0.05",
            "--out",
            str(out),
            "--quiet",
            "--workers",
            "1",
        ]
        assert reproduce(argv) == 0  # fmt: skip
        summary = json.loads((out / "summary.json").read_text())
        finals[name] = summary["tasks"]["press_auto_reset"]["admittance"]["final"]["position"]
    assert np.isfinite(finals["custom"]) and finals["custom"] < 0.8 * finals["shipped"]


def test_the_shipped_tuned_baselines_load_for_every_task_at_the_shipped_periods():
    for name in ("press_auto_reset", "twist_gear_knob", "press_estop", "reset_estop"):
        task = load_task(name)
        for dt in (0.008, 0.05):
            for method in ("admittance_tuned", "cfdl_mfac_tuned"):
                tuned = tuned_baseline(task, method, dt)
                assert np.all(np.isfinite(tuned.u)) and tuned.u[2] > 0


def test_the_station_runs_its_own_tuned_admittance():
    """On the station, admittance_tuned plays the constant tuned on the station, not the
    reduced model's."""
    from station.baselines import STATION_ROBOT
    from station.experiment import build_rig, resolve_scenario, station_job

    task = load_task("press_auto_reset")
    rig = build_rig(station_job(*resolve_scenario("press_auto_reset"), "admittance_tuned", 1))
    context = rig.learner.CreateDefaultContext()
    played = rig.learner.GetOutputPort("schedule").Eval(context).parameters[0]
    np.testing.assert_allclose(played, tuned_baseline(task, "admittance_tuned", 0.008,
                                                      STATION_ROBOT).u)  # fmt: skip
    assert not np.allclose(played, tuned_baseline(task, "admittance_tuned", 0.008).u)


def test_a_station_family_runs_each_member_s_scenario(tmp_path):
    """Each member's override reaches its runs (here the command smoothing, which changes the
    first trial), each member's table is written, and a family of the other fidelity is
    refused in one line."""
    out = tmp_path / "run"
    family = tmp_path / "stations.yaml"
    family.write_text('scenario_overrides: {nominal: "{}", slow: "{servo: '
                      '{lookahead_time_constant_s: 0.15}}"}\n')  # fmt: skip
    argv = ["--fidelity", "station", "--family", str(family), "--tasks", "press_auto_reset",
            "--methods", "admittance", "--iterations", "1", "--out", str(out), "--quiet",
            "--workers", "1"]  # fmt: skip
    assert reproduce(argv) == 0
    finals = [
        json.loads((out / robot / "summary.json").read_text())["tasks"]["press_auto_reset"][
            "admittance"]["final"]["position"]
        for robot in ("nominal", "slow")
    ]  # fmt: skip
    assert finals[0] != finals[1]
    assert "slow" in (out / "robustness.md").read_text()
    wrong = subprocess.run(
        [sys.executable, "-m", "apps.reproduce", "--family", "station", "--methods", "admittance",
         "--iterations", "1", "--out", str(tmp_path / "x"), "--quiet"],
        cwd=ROOT, capture_output=True, text=True,
    )  # fmt: skip
    assert wrong.returncode == 2 and "a station family, not for --fidelity reduced" in wrong.stderr
    assert wrong.stderr.count("\n") == 1


def _run(first: float, worst: float, oscillating: tuple[int, ...] = ()) -> dict:
    """A summary's run: its first trial's RMSE in every signal, its worst trial over it and the
    trials that grew an oscillation."""
    return {"rmse": {"position": [first, first], "force": [first, first]}, "diverged": False,
            "first_trial_ratio_max": {"position": 1.0, "force": worst},
            "oscillating_trials": list(oscillating)}  # fmt: skip


def test_the_robustness_table_counts_a_trial_within_its_held_floor_only_where_it_starts():
    """A learner's trial above 1.05× its first is within its robot's floor where the held
    method that starts with the same first trial (same RMSE, same seeds) repeats it as high;
    a held method that starts elsewhere, or none, is no floor for it."""
    from station.robustness import _markdown, robustness_rows

    def robot(prior_worst: float, held_worst: float) -> dict:
        runs = {"sg_ilc_prior": _run(2.0, prior_worst), "sg_ilc_prior_held": _run(2.0, held_worst),
                "sg_ilc": _run(3.0, 1.2), "admittance": _run(3.0, 1.0)}  # fmt: skip
        return {"tasks": {"reset_estop": runs}, "improvement": {m: {} for m in runs},
                "iterations_to_paper_level": {m: None for m in runs}}  # fmt: skip

    summaries = {"quiet": robot(1.10, 1.12), "loud": robot(1.20, 1.12), "calm": robot(1.04, 1.0)}
    rows = {row["method"]: row for row in robustness_rows(summaries)}
    assert rows["sg_ilc_prior"]["robots_within_bound"] == 1
    assert rows["sg_ilc_prior"]["robots_within_held_floor"] == 2  # quiet and calm, not loud
    assert rows["sg_ilc"]["robots_within_held_floor"] == 0  # Table I repeats at 1.0
    assert rows["sg_ilc_prior_held"]["robots_within_held_floor"] is None
    table = _markdown(list(rows.values()), summaries, "# t")
    assert "1.2 (1 of 3; 2 within their held floor)" in table
    summaries["calm"]["tasks"]["reset_estop"]["sg_ilc_prior_held"] = _run(2.5, 1.0)
    assert robustness_rows(summaries)[0]["robots_within_held_floor"] is None


def test_the_robustness_table_names_the_robots_where_a_method_s_loop_ran_unstable():
    """A trial that grew an oscillation into its end is counted per method and robot, and the
    table names them: an unstable loop is seen beside the errors it leaves."""
    from station.robustness import _markdown, robustness_rows

    def robot(oscillating: tuple[int, ...]) -> dict:
        runs = {"admittance_tuned": _run(1.0, 1.0, oscillating), "admittance": _run(3.0, 1.0)}
        return {"tasks": {"press_estop": runs, "reset_estop": runs},
                "improvement": {m: {} for m in runs},
                "iterations_to_paper_level": {m: None for m in runs}}  # fmt: skip

    summaries = {"nominal": robot(()), "smoothing_20ms": robot((1, 2, 3))}
    rows = {row["method"]: row for row in robustness_rows(summaries)}
    assert rows["admittance_tuned"]["oscillating_on"] == {"smoothing_20ms": 6}
    assert rows["admittance"]["oscillating_on"] == {}
    table = _markdown(list(rows.values()), summaries, "# t")
    lines = {line.split(" | ")[0]: line for line in table.splitlines() if line.startswith("| ")}
    assert lines["| Admittance, tuned on the robot"].endswith("| — | smoothing_20ms (6) |")
    assert lines["| Admittance (Table I)"].endswith("| — | — |")
