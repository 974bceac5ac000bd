"""The station apps: run_task's run directory, record_reference's CSV, the station reproduction,
the switch-event extraction, and one-line errors (exit 2) for a user's bad input."""

from __future__ import annotations

import json
import pickle
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import fields
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from pydrake.common.yaml import yaml_load_typed
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.analysis import Simulator

from apps import locate_switch_box, record_reference, reproduce, run_task
from apps.cli import run_main
from station.episode_recording import MeshcatReplays, SwitchEventLog, quiet_meshcat, switch_events
from station.experiment import STATION_REFERENCES_DIR, load_station_reference
from station.iteration_runner import RunResult
from station.reference_recording import check_reference, recording_path
from station.scenario import (
    BASES_DIR,
    SCENARIOS_DIR,
    Scenario,
    apply_overrides,
    load_scenario,
)
from station.station_rig import build_scripted_rig, stroke_samples, task_stroke
from station.task_run import TaskRunSettings, prepare_run
from station.task_run import run_task as run_station_task
from station.tasks import TaskError, load_csv_table

REPO = Path(__file__).resolve().parent.parent
PRESS = str(SCENARIOS_DIR / "press_auto_reset.yaml")
TASKS = ("press_auto_reset", "twist_gear_knob", "press_estop", "reset_estop")
#: Scenario fields a run may set without a reference of its own.
OTHER_RUN_SETTINGS = ("{control_period_s: 0.002, plant_config: {time_step: 0.002}, learner: sg_ilc,"
                      " hardware: true, hardware_interface: {controller_rate_hz: 500.0},"
                      " ft_sensor: {force_noise_std_N: 0.2, noise_seed: 5,"
                      " sample_period_s: 0.002},"
                      " visualization: {enable_meshcat_creation: true}}")  # fmt: skip
SUMMARY_RUN_KEYS = {"rmse", "final", "mdr", "diverged", "diverged_at", "aborted",
                    "first_trial_ratio_max", "oscillating_trials", "learner",
                    "switch_events"}  # fmt: skip


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("run_task")
    argv = ["--scenario", PRESS, "--method", "sg_ilc", "--iterations", "2", "--out", str(out)]
    assert run_task.main([*argv, "--graphviz", "--quiet"]) == 0
    return out


def test_run_task_writes_the_run_directory(run_dir: Path) -> None:
    names = ["scenario.yaml", "summary.json", "metrics.csv", "learning_curve.png",
             "tracking.png", "replay_first.html", "replay_last.html", "diagram.dot"]  # fmt: skip
    for name in names:
        assert (run_dir / name).stat().st_size > 0, name
    if Path("/usr/bin/dot").is_file():
        assert (run_dir / "diagram.svg").read_text().lstrip().startswith("<?xml")
    for name in ("replay_first.html", "replay_last.html"):
        html = (run_dir / name).read_text()
        assert "<html" in html.lower() and "animation" in html.lower()
    assert load_scenario(str(run_dir / "scenario.yaml")).task == "press_auto_reset"
    rows = (run_dir / "metrics.csv").read_text().strip().splitlines()
    assert rows[0].startswith("iteration,rmse_position,rmse_force") and len(rows) == 3


def test_run_task_summary_has_the_reduced_schema_and_switch_events(run_dir: Path) -> None:
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["fidelity"] == "station" and summary["iterations"] == 2
    assert summary["control_period"] == 0.008
    for key in ("improvement", "iterations_to_paper_level", "paper", "wall_time_s"):
        assert key in summary
    run = summary["tasks"]["press_auto_reset"]["sg_ilc"]
    assert set(run) == SUMMARY_RUN_KEYS
    assert len(run["rmse"]["position"]) == len(run["rmse"]["force"]) == 2
    assert all(np.isfinite(run["rmse"]["force"]))
    events = summary["switch_events"]
    assert len(events) == 2 and all(isinstance(e, list) for e in events)
    assert events == run["switch_events"]
    seen = [event for iteration in events for event in iteration]
    # The button is read from the switch box's own state; pressing it is momentary.
    assert "button_1 pressed" in seen and "button_1 released" in seen
    assert seen.index("button_1 pressed") < seen.index("button_1 released")


def test_live_meshcat_shows_the_iteration_and_rmse(tmp_path: Path) -> None:
    meshcat = quiet_meshcat()
    settings = TaskRunSettings(PRESS, "admittance", 1, tmp_path, show_progress=False)
    outcome = run_station_task(prepare_run(settings), meshcat)
    labels = meshcat.GetButtonNames()
    assert len(labels) == 1 and labels[0].startswith("iteration 1: RMSE x "), labels
    assert outcome.summary["replays"]["last_iteration"] == 1
    assert (tmp_path / "replay_first.html").read_text() == (
        tmp_path / "replay_last.html"
    ).read_text()


def test_a_run_reads_its_scenario_file_once(tmp_path: Path, monkeypatch) -> None:
    """The app resolves the scenario once (its file and base, overrides, --hardware) and the
    job carries it: nothing downstream reads the file again."""
    reads = []
    read_text = Path.read_text

    def counting(path: Path, *args, **kwargs) -> str:
        reads.append(path.resolve())
        return read_text(path, *args, **kwargs)

    monkeypatch.setattr(Path, "read_text", counting)
    seed = "{ft_sensor: {noise_seed: 3}}"
    argv = ["--scenario", PRESS, "--method", "admittance", "--iterations", "1", "--quiet",
            "--out", str(tmp_path / "run"), "--override", seed]  # fmt: skip
    assert run_task.main(argv) == 0
    assert reads.count(Path(PRESS).resolve()) == 1, reads
    assert reads.count((BASES_DIR / "station.yaml").resolve()) == 1, reads
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["overrides"] == seed
    assert load_scenario(tmp_path / "run" / "scenario.yaml").ft_sensor.noise_seed == 3


def test_a_diverged_run_still_writes_both_replays(tmp_path: Path) -> None:
    # Divergence at the 2nd of 5 iterations: its episode (recording) becomes the last replay.
    first, last = tmp_path / "first.html", tmp_path / "last.html"
    replays = MeshcatReplays(quiet_meshcat(), 5, first, last)
    replays.attach(None)
    replays.after_episode(0, None, {})
    assert first.is_file() and not last.exists()
    replays.finish(RunResult(diverged=True, diverged_at=1))
    assert last.is_file() and replays.last_iteration == 1


def test_the_switch_event_table_says_when_none_could_be_read() -> None:
    from station.report import switch_event_lines

    station = {"tasks": {"press_auto_reset": {"sg_ilc": {"switch_events": [
        ["button_1 pressed", "button_1 released"], []]}}}}  # fmt: skip
    lines = switch_event_lines(station)
    assert lines[-1] == "| press_auto_reset | SG-ILC (ours) | 1/2 |  |", lines
    never = {"tasks": {"press_auto_reset": {"admittance": {"switch_events": [[], []]}}}}
    assert switch_event_lines(never)[-1] == (
        "| press_auto_reset | Admittance (Table I) | 0/2 (never operated the switch) |  |"
    )
    robot = {"tasks": {"press_auto_reset": {"sg_ilc": {"switch_events": []}}}}
    assert switch_event_lines(robot)[-1] == (
        "Switch events: none read (on the robot there is no switch state)."
    )
    assert switch_event_lines({"tasks": {"press_auto_reset": {"sg_ilc": {}}}}) == []  # reduced


def test_switch_events_from_state_samples() -> None:
    # Columns: button_1.pressed, button_2.pressed, knob.position_index, estop.latched,
    # estop.latch_state (0 unlatched, 1 latched, 2 released).
    states = np.array([
        [0, 0, 0, 0, 0], [1, 0, 0, 0, 0], [1, 0, 0, 0, 0], [0, 0, 0, 0, 0],
        [0, 0, 1, 0, 0], [0, 0, 1, 1, 1], [0, 0, 1, 0, 2], [0, 0, 1, 0, 0],
    ])  # fmt: skip
    assert switch_events(states) == [
        "button_1 pressed", "button_1 released", "knob 0->1", "estop latched",
        "estop released", "estop re-armed",
    ]  # fmt: skip
    assert switch_events(states[:1]) == []


def test_switch_event_log_reads_the_station(tmp_path: Path) -> None:
    # A scripted press (position control, no learner) through the event log's monitor.
    scenario = load_scenario("press_auto_reset")
    rig = build_scripted_rig(scenario, stroke_samples(task_stroke(scenario), 0.008))
    simulator = Simulator(rig.diagram)
    log = SwitchEventLog()
    log.attach(SimpleNamespace(simulator=simulator, rig=rig, add_monitor=simulator.set_monitor))
    for k in range(2):  # two episodes from the same start: one list of events each
        simulator.get_mutable_context().SetTime(0.0)
        rig.start_episode(simulator.get_mutable_context())
        simulator.Initialize()
        simulator.AdvanceTo(rig.duration_s)
        log.after_episode(k, None, {})
    assert log.per_iteration == [["button_1 pressed", "button_1 released"]] * 2
    assert 0.2 < log.times[0][0] < log.times[0][1] < 2.0


def test_record_reference_writes_a_task_file_reference(tmp_path: Path) -> None:
    out = tmp_path / "press_reference.csv"
    argv = ["--scenario", PRESS, "--out", str(out), "--slowdown", "2", "--repeats", "2"]
    assert record_reference.main(argv) == 0
    table = load_csv_table(out, ["t_s", "v", "x", "f"], "reference_csv")  # the task files' loader
    assert table[0, 0] == 0.0 and table[-1, 0] == pytest.approx(2.0)
    np.testing.assert_allclose(np.diff(table[:, 0]), 0.008, atol=1e-9)
    assert table[0, 2] == pytest.approx(-0.002, abs=5e-5)  # starts at the start gap
    assert table[:, 2].max() > 0.003  # through the switch...
    assert table[:, 3].min() < -3.0  # ...which pushes back (f < 0)
    assert abs(table[0, 3]) < 0.2 and abs(table[-1, 3]) < 0.2
    np.testing.assert_allclose(np.gradient(table[:, 2], table[:, 0]), table[:, 1], atol=2e-3)
    # Beside it, the scenario it was recorded with, headed by the command.
    recording = recording_path(out)
    assert recording.name == "press_reference.scenario.yaml"
    text = recording.read_text()
    assert "python -m apps.record_reference --scenario" in text.splitlines()[1]
    assert yaml_load_typed(schema=Scenario, data=text) == load_scenario(PRESS)


def test_the_smoothing_members_own_references_fit_them_and_differ_from_the_shipped() -> None:
    """The `station_own_references` family: each member's four references were recorded on its
    scenario, and at the task's speed a lagging servo's demonstration is another one."""
    from station.families import load_family

    family = load_family("station_own_references")
    assert set(family.references) == set(family.overrides) == {"smoothing_20ms", "smoothing_150ms"}
    for member, directory in family.references.items():
        for task in TASKS:
            path = directory / f"{task}_reference.csv"
            scenario = apply_overrides(load_scenario(task), family.overrides[member])
            check_reference(path, scenario, task)
            recorded = yaml_load_typed(schema=Scenario, data=recording_path(path).read_text())
            assert recorded == scenario
            own, shipped = load_station_reference(task, path), load_station_reference(task)
            assert not np.allclose(own[:, 3], shipped[:, 3], atol=1e-3)


def test_shipped_station_references_load_and_fit_their_scenarios() -> None:
    for task in TASKS:
        table = load_station_reference(task)
        path = STATION_REFERENCES_DIR / f"{task}_reference.csv"
        assert path.is_file() and recording_path(path).is_file()
        assert table[0, 0] == 0.0 and table[-1, 0] >= 2.0 - 1e-9
        assert np.abs(table[:, 3]).max() > 0.04  # every task meets a resistance
        scenario = load_scenario(task)
        check_reference(path, scenario, task)  # recorded for the shipped scenario
        # ... which a 500 Hz e-Series run on hardware, noise and the learner may change.
        check_reference(path, apply_overrides(scenario, OTHER_RUN_SETTINGS), task)
        with pytest.raises(TaskError, match="recorded with geometry "):
            check_reference(path, apply_overrides(scenario, "{geometry: {start_gap_m: 0.003}}"),
                            task)  # fmt: skip
        # The datasheet preset's knob and e-stop are other switches; its buttons are the same.
        datasheet = apply_overrides(scenario, "{switch_preset: datasheet}")
        if task == "press_auto_reset":
            check_reference(path, datasheet, task)
        else:
            with pytest.raises(
                TaskError, match=r"recorded with switch_preset 'paper' \((knob|estop) "
            ):
                check_reference(path, datasheet, task)
    knob = STATION_REFERENCES_DIR / "twist_gear_knob_reference.csv"
    with pytest.raises(TaskError, match="recorded with task 'twist_gear_knob'"):
        check_reference(knob, load_scenario("press_auto_reset"), "press_auto_reset")


def test_a_run_with_its_own_reference_keeps_it_and_resumes_on_it(tmp_path: Path) -> None:
    """The datasheet e-stop (44 N to latch): the shipped reference (paper, 8 N) is refused
    (test_bad_input_is_one_line_and_exit_2); with one recorded for the scenario the learner
    latches it, and a resumed run goes on with the run's copy."""
    datasheet = ("{switch_preset: datasheet, cap_pad_mesh_resolution_hint_m: 0.002,"
                 " geometry: {estop_press_depth_m: 0.008}}")  # fmt: skip
    estop = str(SCENARIOS_DIR / "press_estop.yaml")
    reference = tmp_path / "press_estop_reference.csv"
    argv = ["--scenario", estop, "--out", str(reference), "--repeats", "1", "--override", datasheet]
    assert record_reference.main(argv) == 0
    out = tmp_path / "run"
    argv = ["--scenario", estop, "--method", "sg_ilc_prior", "--iterations", "3", "--out",
            str(out), "--override", datasheet, "--reference", str(reference),
            "--quiet"]  # fmt: skip
    assert run_task.main(argv) == 0
    assert (out / "reference.csv").read_bytes() == reference.read_bytes()
    assert (out / "reference.scenario.yaml").read_text() == recording_path(reference).read_text()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["reference"] == str(reference)
    assert "estop latched" in summary["switch_events"][-1]  # learned to push 44 N
    reference.unlink()  # the run goes on with its own copy
    assert run_task.main(["--resume", str(out), "--iterations", "4", "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary["switch_events"]) == 4 and "estop latched" in summary["switch_events"][-1]


def test_reproduce_on_the_station(tmp_path: Path) -> None:
    argv = ["--fidelity", "station", "--tasks", "press_auto_reset", "--methods", "admittance",
            "--iterations", "1", "--out", str(tmp_path), "--workers", "1", "--quiet"]  # fmt: skip
    assert reproduce.main(argv) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["fidelity"] == "station"
    run = summary["tasks"]["press_auto_reset"]["admittance"]
    assert len(run["rmse"]["position"]) == 1 and len(run["switch_events"]) == 1
    for name in ("table.md", "table.csv", "press_auto_reset.png"):
        assert (tmp_path / name).stat().st_size > 0


def test_reproduce_takes_references_recorded_for_its_overrides(tmp_path: Path) -> None:
    override = "{geometry: {button_press_depth_m: 0.005}}"  # refused with the shipped reference
    references = tmp_path / "references"
    references.mkdir()
    argv = ["--scenario", PRESS, "--out", str(references / "press_auto_reset_reference.csv"),
            "--repeats", "1", "--override", override]  # fmt: skip
    assert record_reference.main(argv) == 0
    argv = ["--fidelity", "station", "--tasks", "press_auto_reset", "--methods", "admittance",
            "--iterations", "1", "--out", str(tmp_path / "out"), "--workers", "1", "--quiet",
            "--override", override, "--references", str(references)]  # fmt: skip
    assert reproduce.main(argv) == 0
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert len(summary["tasks"]["press_auto_reset"]["admittance"]["rmse"]["position"]) == 1


def test_a_station_family_member_tracks_the_references_recorded_on_it(tmp_path: Path) -> None:
    """A member whose scenario the shipped reference does not fit (a deeper press: refused)
    runs on its own recorded references (`scenario_references`, relative to the family file);
    the other member keeps the shipped ones."""
    deep = "{geometry: {button_press_depth_m: 0.005}}"
    references = tmp_path / "deep"
    references.mkdir()
    argv = ["--scenario", PRESS, "--out", str(references / "press_auto_reset_reference.csv"),
            "--repeats", "1", "--override", deep]  # fmt: skip
    assert record_reference.main(argv) == 0
    family = tmp_path / "family.yaml"
    family.write_text(f'scenario_overrides: {{nominal: "{{}}", deep: "{deep}"}}\n'
                      "scenario_references: {deep: deep}\n")  # fmt: skip
    argv = ["--fidelity", "station", "--family", str(family), "--tasks", "press_auto_reset",
            "--methods", "admittance", "--iterations", "1", "--out", str(tmp_path / "out"),
            "--workers", "1", "--quiet"]  # fmt: skip
    assert reproduce.main(argv) == 0
    for robot in ("nominal", "deep"):
        summary = json.loads((tmp_path / "out" / robot / "summary.json").read_text())
        assert len(summary["tasks"]["press_auto_reset"]["admittance"]["rmse"]["position"]) == 1


@pytest.mark.parametrize(
    "app,argv,names",
    [
        (run_task, ["--scenario", "no/such/scenario.yaml", "--method", "sg_ilc"],
         ["no/such/scenario.yaml", "not found"]),
        (run_task, ["--scenario", PRESS, "--method", "magic"], ["--method", "magic", "sg_ilc"]),
        (run_task, ["--scenario", PRESS, "--method", "sg_ilc", "--override", "{learner: x}"],
         ["press_auto_reset.yaml", "learner"]),
        (run_task, ["--scenario", PRESS, "--hardware", "--override",
                    "{hardware_interface: {robot_ip: 10.1.2.3}}"],
         ["press_auto_reset.yaml", "hardware_interface.robot_ip", "allow_non_loopback"]),
        (run_task, ["--scenario", PRESS, "--hardware", "--override", "{control_period_s: 0.004}"],
         ["hardware_interface.controller_rate_hz", "0.008 s"]),
        (run_task, ["--scenario", PRESS, "--hardware", "--override",
                    "{hardware_interface: {ft_source: !Nope {}}}"],
         ["hardware_interface.ft_source", "!Nope", "!OptoForceEthernetConfig"]),
        (run_task, ["--scenario", PRESS, "--hardware", "--override",
                    "{hardware_interface: {robot_ip: 127.0.0.2, connect_timeout_s: 0.2}}"],
         ["hardware_interface.robot_ip 127.0.0.2", "port 30004", "emulate_ur"]),
        (run_task, ["--scenario", str(SCENARIOS_DIR / "press_estop.yaml"), "--override",
                    "{switch_preset: datasheet}"],
         ["press_estop_reference.csv", "recorded with switch_preset 'paper' (estop preload_N 0.7)",
          "this run has 'datasheet' (30.0)", "python -m apps.record_reference --scenario",
          "--reference FILE"]),
        (run_task, ["--scenario", PRESS, "--override", "{servo: {kp: 1}}"],
         ["press_auto_reset.yaml (override", "servo.kp: got 1, accepted a list of numbers"]),
        (run_task, ["--scenario", PRESS, "--override", "{task: ["],
         ["press_auto_reset.yaml (override", "YAML syntax", "at line 1, column 9"]),
        (run_task, ["--scenario", str(SCENARIOS_DIR / "twist_gear_knob.yaml"), "--hardware"],
         ["twist_gear_knob leaves its switch changed", "run it from a terminal"]),
        (reproduce, ["--fidelity", "station", "--tasks", "press_auto_reset", "reset_estop",
                     "--hardware"], ["reset_estop leaves its switch changed"]),
        (run_task, ["--scenario", str(REPO / "README.md")],
         ["README.md: not a .yaml or .yml file (or a shipped name: press_auto_reset,"]),
        (run_task, ["--scenario", PRESS, "--reference", "nowhere.csv"],
         ["--reference", "nowhere.csv", "not a file"]),
        (reproduce, ["--references", str(REPO / "models")], ["--references", "--fidelity station"]),
        (reproduce, ["--fidelity", "station", "--tasks", "press_estop", "--override",
                     "{geometry: {estop_press_depth_m: 0.007}}"],
         ["press_estop_reference.csv", "recorded with geometry", "--references DIR"]),
        (record_reference, ["--scenario", str(SCENARIOS_DIR / "press_estop.yaml"), "--repeats",
                            "1", "--override", "{switch_preset: datasheet}"],
         ["press_estop.yaml", "did not operate the switch: expected estop latched",
          "geometry.estop_press_depth_m", "nothing written"]),
        (record_reference, ["--scenario", "nowhere.yaml"], ["nowhere.yaml", "not found"]),
        (record_reference, ["--scenario", PRESS, "--slowdown", "0.5"], ["--slowdown", ">= 1"]),
    ],
)  # fmt: skip
def test_bad_input_is_one_line_and_exit_2(
    app, argv: list[str], names: list[str], tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    out = tmp_path / "out.csv" if app is record_reference else tmp_path / "run"
    with pytest.raises(SystemExit) as exit_info:
        run_main(app.PROG, lambda: app.main([*argv, "--out", str(out)]))
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    for name in names:
        assert name in err, err
    assert not out.exists()  # nothing written


@pytest.mark.parametrize(
    ("app", "argv"),
    [
        (run_task, ["--scenario", PRESS, "--method", "sg_ilc", "--iterations", "1"]),
        (reproduce, ["--tasks", "press_auto_reset", "--methods", "admittance"]),
        (record_reference, ["--scenario", PRESS]),
    ],
)  # fmt: skip
def test_an_output_that_cannot_be_written_is_refused_with_the_arguments(
    app, argv: list[str], tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    # Refused while the arguments are read, before any work: the apps used to raise
    # FileNotFoundError when they wrote, reproduce after running every job. Here a file stands
    # where a directory must be (the tests run as root, whom permissions do not stop), and
    # record_reference, whose directory must exist, writes into /proc, which takes no files.
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    out = Path("/proc/ref.csv") if app is record_reference else blocker / "run"
    with pytest.raises(SystemExit) as exit_info:
        app.parse_args([*argv, "--out", str(out)])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    where = out.parent if app is record_reference else out
    assert err.count("\n") == 1 and f"--out: cannot write in {where} (" in err, err


def test_checking_an_output_directory_leaves_no_trace(tmp_path: Path) -> None:
    out = tmp_path / "new" / "run"
    run_task.parse_args(["--scenario", PRESS, "--method", "sg_ilc", "--out", str(out)])
    assert not (tmp_path / "new").exists()  # made for the check, removed again


@pytest.mark.parametrize(
    "argv,names",
    [
        (["--scenario", PRESS, "--standoff-m", "0.5"], ["--standoff-m", "0-0.05"]),
        (["--scenario", PRESS, "--override", "{hardware_interface: {robot_ip: 10.1.2.3}}"],
         ["press_auto_reset.yaml", "hardware_interface.robot_ip", "allow_non_loopback"]),
        (["--scenario", PRESS, "--override",
          "{hardware_interface: {robot_ip: 127.0.0.2, connect_timeout_s: 0.2}}"],
         ["robot_ip 127.0.0.2", "port 30004", "emulate_ur"]),
        (["--scenario", "nowhere.yaml"], ["nowhere.yaml", "not found"]),
    ],
)  # fmt: skip
def test_locate_switch_box_bad_input_is_one_line_and_exit_2(
    argv: list[str], names: list[str], capsys: pytest.CaptureFixture
) -> None:
    with pytest.raises(SystemExit) as exit_info:
        run_main(locate_switch_box.PROG, lambda: locate_switch_box.main(argv))
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    for name in names:
        assert name in err, err


def test_placement_error_reads_a_known_offset_back() -> None:
    from station.geometry import (
        make_controller_plant,
        solve_positions,
        start_positions,
        task_frames,
        tip_target,
    )
    from station.hardware.placement import placement_error

    scenario = load_scenario("press_auto_reset")
    frames = task_frames(scenario)
    plant, _, tool = make_controller_plant()
    at_device = tip_target(frames, 0.0, axial_m=0.0)
    shift = np.array([0.003, -0.002, 0.004])  # the real device, against the model's
    standoff = 0.0015  # and a shim between it and the tool end
    X = RigidTransform(
        at_device.rotation() @ RotationMatrix.MakeZRotation(np.radians(5.0)),
        at_device.translation() + shift - standoff * at_device.rotation().col(2),
    )
    q = solve_positions(plant, tool, frames.tip_frame, X, seed=start_positions(scenario))
    error = placement_error(scenario, q, standoff)
    np.testing.assert_allclose(error.offset_W_m, shift, atol=1e-7)
    axis = at_device.rotation().col(2)
    assert error.axial_m == pytest.approx(shift @ axis, abs=1e-7)
    assert error.lateral_m == pytest.approx(np.linalg.norm(shift - (shift @ axis) * axis), abs=1e-7)
    assert error.tilt_deg == pytest.approx(0.0, abs=1e-3)
    assert error.turn_deg == pytest.approx(5.0, abs=1e-3)
    moved = apply_overrides(scenario, f"{{switch_box: {{xyz_m: {error.switch_box_xyz_m}}}}}")
    assert placement_error(moved, q, standoff).lateral_m < 1e-5  # the model is there now
    assert abs(placement_error(moved, q, standoff).axial_m) < 1e-5


def test_a_scenario_that_asks_for_meshcat_gets_the_live_view(tmp_path: Path) -> None:
    command = [sys.executable, "-m", "apps.run_task", "--scenario", PRESS, "--method",
               "admittance", "--iterations", "1", "--out", str(tmp_path / "run"), "--quiet",
               "--override", "{visualization: {enable_meshcat_creation: true}}"]  # fmt: skip
    done = subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=120,
                          stdin=subprocess.DEVNULL)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("Meshcat: http://"), done.stdout[:200]


def test_command_line_error_is_one_line() -> None:
    command = [sys.executable, "-m", "apps.run_task", "--scenario", "missing.yaml",
               "--method", "sg_ilc", "--out", "/tmp/never_written"]  # fmt: skip
    done = subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert done.stderr.strip().count("\n") == 0 and "missing.yaml" in done.stderr, done.stderr


def test_sigusr1_prints_where_the_run_is_and_the_run_goes_on(tmp_path: Path) -> None:
    out = tmp_path / "run"
    command = [sys.executable, "-m", "apps.run_task", "--scenario",
               "station/scenarios/press_auto_reset.yaml", "--iterations", "15", "--out", str(out),
               "--quiet"]  # fmt: skip
    proc = subprocess.Popen(command, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)  # fmt: skip
    deadline = time.monotonic() + 60.0
    while not (out / "checkpoint.json").exists() and time.monotonic() < deadline:
        time.sleep(0.05)  # past the first iteration: in main, the handler registered
    proc.send_signal(signal.SIGUSR1)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert "Current thread" in err and "iteration_runner.py" in err, err
    assert json.loads((out / "summary.json").read_text())["iterations"] == 15


def test_resume_goes_on_exactly_as_an_unbroken_run(run_dir: Path, tmp_path: Path) -> None:
    # run_dir: 2 iterations of SG-ILC. Resumed to 3, it must equal a run of 3 from scratch:
    # same RMSE and the same learner state after every iteration (noise is seeded by iteration).
    resumed = tmp_path / "resumed"
    shutil.copytree(run_dir, resumed)
    assert run_task.main(["--resume", str(resumed), "--iterations", "3", "--quiet"]) == 0
    unbroken = tmp_path / "unbroken"
    argv = ["--scenario", PRESS, "--method", "sg_ilc", "--iterations", "3", "--out", str(unbroken)]
    assert run_task.main([*argv, "--quiet"]) == 0
    a, b = (json.loads((d / "checkpoint.json").read_text()) for d in (resumed, unbroken))
    assert a["iterations_completed"] == b["iterations_completed"] == 3
    assert a["rmse"] == b["rmse"]
    assert a["state_sha256"] == b["state_sha256"] and len(set(a["state_sha256"])) == 3
    assert len(a["switch_events"]) == len(a["wall_s"]) == 3
    summary = json.loads((resumed / "summary.json").read_text())
    run = summary["tasks"]["press_auto_reset"]["sg_ilc"]
    assert summary["resumed_at"] == 3 and run["rmse"] == a["rmse"]
    assert summary["wall_time_s"] >= sum(a["wall_s"])  # the whole run's, not this process's
    # The first episode's replay is the original run's, kept.
    first = (resumed / "replay_first.html").read_bytes()
    assert first == (run_dir / "replay_first.html").read_bytes()


@pytest.mark.parametrize(
    ("argv", "names"),
    [
        (["--iterations", "2"], ["checkpoint.pkl", "nothing to resume", "--iterations > 2"]),
        (["--iterations", "3", "--method", "cfdl_mfac"], ["--resume", "drop --method"]),
        # A simulated run is never continued on the robot.
        (["--iterations", "3", "--hardware"],
         ["checkpoint.pkl", "made in simulation", "without --hardware"]),
    ],
)  # fmt: skip
def test_resume_errors_are_one_line(
    run_dir: Path, argv: list[str], names: list[str], capsys: pytest.CaptureFixture
) -> None:
    before = (run_dir / "checkpoint.json").read_text()
    with pytest.raises(SystemExit) as exit_info:
        run_main(run_task.PROG, lambda: run_task.main(["--resume", str(run_dir), *argv]))
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and all(name in err for name in names), err
    assert (run_dir / "checkpoint.json").read_text() == before  # nothing touched


def test_resume_of_a_directory_without_checkpoint(tmp_path: Path, capsys) -> None:
    (tmp_path / "scenario.yaml").write_text((SCENARIOS_DIR / "press_auto_reset.yaml").read_text())
    with pytest.raises(SystemExit) as exit_info:
        run_main(run_task.PROG, lambda: run_task.main(["--resume", str(tmp_path), "--quiet"]))
    assert exit_info.value.code == 2
    # Said before the run's scenario is read (a directory without one was "scenario file not
    # found"), and also with the scenario there.
    assert f"{tmp_path} is not a run directory (no checkpoint.pkl)" in capsys.readouterr().err


def test_resume_without_the_runs_reference_copy_is_refused(
    run_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    # Not silently the task's default reference: the run goes on with the one it started with.
    broken = tmp_path / "broken"
    shutil.copytree(run_dir, broken)
    (broken / "reference.csv").unlink()
    before = (broken / "checkpoint.json").read_text()
    with pytest.raises(SystemExit) as exit_info:
        run_main(run_task.PROG, lambda: run_task.main(["--resume", str(broken), "--iterations",
                                                       "3", "--quiet"]))  # fmt: skip
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{broken / 'reference.csv'}: missing" in err, err
    assert (broken / "checkpoint.json").read_text() == before


def _of_another_version(good: bytes) -> bytes:
    """The checkpoint as an older layout of the learner's memory would have pickled it."""
    checkpoint = pickle.loads(good)  # noqa: S301 - this test's own run
    del vars(checkpoint.learner_state[1])[fields(checkpoint.learner_state[1])[-1].name]
    return pickle.dumps(checkpoint)


@pytest.mark.parametrize("damage", ["truncated", "text", "another object", "another version"])
def test_resume_of_a_damaged_checkpoint_is_one_line(
    run_dir: Path, tmp_path: Path, damage: str, capsys: pytest.CaptureFixture
) -> None:
    damaged = tmp_path / "damaged"
    shutil.copytree(run_dir, damaged)
    path = damaged / "checkpoint.pkl"
    good = path.read_bytes()
    path.write_bytes(
        {"truncated": lambda: good[:100], "text": lambda: b"garbage\n",
         "another object": lambda: pickle.dumps([1]),
         "another version": lambda: _of_another_version(good)}[damage]()
    )  # fmt: skip
    with pytest.raises(SystemExit) as exit_info:
        run_main(run_task.PROG, lambda: run_task.main(["--resume", str(damaged), "--quiet"]))
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{path}: " in err and "checkpoint" in err, err
    if damage == "another version":
        assert "written by another version of this code" in err and "afresh" in err, err


def test_a_run_directory_is_not_overwritten_by_accident(run_dir: Path, capsys) -> None:
    before = (run_dir / "checkpoint.json").read_text()
    argv = ["--scenario", PRESS, "--iterations", "1", "--out", str(run_dir), "--quiet"]
    with pytest.raises(SystemExit) as exit_info:
        run_main(run_task.PROG, lambda: run_task.main(argv))
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "holds a run already" in err and "--overwrite" in err, err
    assert (run_dir / "checkpoint.json").read_text() == before
