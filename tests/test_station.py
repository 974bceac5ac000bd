"""System tests of the simulated station: scenarios, the port contract, each switch operation with
a scripted motion through the task-axis adapter, the admittance loop, and one learning iteration.

Success of an operation is read from the switch box's own `switch_state` output (the switch
mechanics' flags), never from the controller's signals.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from pydrake.geometry import Meshcat, Role
from pydrake.systems.analysis import Simulator

from station.experiment import resolve_scenario, run_job, station_job
from station.families import load_family
from station.geometry import make_controller_plant
from station.iteration_runner import IterationRunner
from station.make_station import MakeStation
from station.metrics import episode_rmse
from station.scenario import (
    BASES_DIR,
    SCENARIOS_DIR,
    Scenario,
    apply_overrides,
    dump_scenario,
    load_scenario,
    validate_scenario,
)
from station.sim_station import build_sim_station
from station.station_rig import (
    StationRig,
    build_scripted_rig,
    build_station_rig,
    reference_samples,
    run_scripted,
    station_task_reference,
    stroke_samples,
    task_stroke,
)
from station.tasks import TaskError, load_task
from station.yaml_errors import schema_problem
from systems import safety_supervisor as ss
from systems.switch_laws import DATASHEET, estop_preset

TASKS = ("press_auto_reset", "twist_gear_knob", "press_estop", "reset_estop")
# switch_state rows: button_1.pressed, button_2.pressed, knob.position_index, estop.latched,
# estop.latch_state (0 unlatched, 1 latched, 2 released).
BUTTON_1, KNOB, ESTOP_LATCHED, LATCH_STATE = 0, 2, 3, 4
QUIET = "{ft_sensor: {force_noise_std_N: 0.0, torque_noise_std_Nm: 0.0}}"


# ---------------------------------------------------------------------------------------------
# Scenarios
# ---------------------------------------------------------------------------------------------


def test_every_task_has_a_valid_scenario_file() -> None:
    for task in TASKS:
        scenario = load_scenario(task)
        assert scenario.task == task and not scenario.hardware
        assert (SCENARIOS_DIR / f"{task}.yaml").is_file()
    assert load_scenario("twist_gear_knob").resolved_tool_end == "knob"
    assert load_scenario("reset_estop").resolved_device == "estop"
    assert "plant_config:\n  time_step: 0.004" in dump_scenario(Scenario())


def test_overrides_and_bad_values_name_the_file_and_the_field() -> None:
    scenario = load_scenario("press_auto_reset", "{switch_preset: datasheet, device: button_2}")
    assert scenario.switch_preset == "datasheet" and scenario.resolved_device == "button_2"
    assert apply_overrides(scenario, "{hardware: true}").hardware
    cases = [
        ("{switch_preset: catalogue}", "switch_preset"),
        ("{control_period_s: 0.005}", "control_period_s"),
        ("{learner: magic}", "learner"),
        ("{device: knob}", "device"),
        ("{servo: {kp: [1, 2]}}", "servo.kp"),
        ("{ft_sensor: {force_noise_std_N: -1}}", "ft_sensor.force_noise_std_N"),
        ("{no_such_field: 1}", "no_such_field"),
        ("{geometry: {start_gap_m: 0.003}", "YAML syntax: expected ',' or '}'"),  # no brace
    ]
    for override, field_name in cases:
        with pytest.raises(TaskError) as error:
            load_scenario("press_auto_reset", override)
        message = str(error.value)
        assert "press_auto_reset.yaml" in message and field_name in message, message
        assert "\n" not in message


@pytest.mark.parametrize(
    ("override", "message"),
    [
        (
            "{geometry: {start_gap: 0.003}}",
            "geometry.start_gap: unknown field; accepted: start_gap_m,",
        ),
        (
            "{hardware_interface: {safety: {max_forc: 20.0}}}",
            "hardware_interface.safety.max_forc: unknown field; accepted: control_period_s, "
            "max_force,",
        ),
        (  # the tag chooses the variant whose fields are listed: an ATI has no `speed`
            "{hardware_interface: {ft_source: !AtiNetFtConfig {speed: 2}}}",
            "hardware_interface.ft_source.speed: unknown field; accepted: kind, host, port, "
            "allow_non_loopback, counts_per_force, counts_per_torque, error_mask, stale_after_s",
        ),
        (
            "{hardware_interface:{robot_ip:10.0.0.3}}",
            "hardware_interface.robot_ip:10.0.0.3: unknown field; accepted: robot_ip,",
        ),
        # Values of the wrong type: Drake's loader named no field for the first two and raised
        # a bare TypeError / AssertionError for the next two.
        ("{control_period_s: fast}", "control_period_s: got 'fast', accepted a number"),
        (
            "{ft_sensor: {force_bias_N: [1, x, 2]}}",
            "ft_sensor.force_bias_N[1]: got 'x', accepted a number",
        ),
        ("{servo: {kp: 1}}", "servo.kp: got 1, accepted a list of numbers"),
        ("{geometry: 1}", "geometry: got 1, accepted a mapping of start_gap_m,"),
        ("{hardware: maybe}", "hardware: got 'maybe', accepted true or false"),
        (
            "{hardware_interface: {ft_source: !AtiNetFtConfig {port: http}}}",
            "hardware_interface.ft_source.port: got 'http', accepted an integer",
        ),
        # A scalar for the F/T choice: Drake's loader read `3` as an OptoForce of kind 3.
        (
            "{hardware_interface: {ft_source: 3}}",
            "hardware_interface.ft_source: got 3, accepted one of !OptoForceEthernetConfig {...},"
            " !AtiNetFtConfig {...}, !RtdeTcpForceConfig {...}",
        ),
        (
            "{hardware_interface: {ft_source: !AtiNetFtConfig 3}}",
            "hardware_interface.ft_source: got !AtiNetFtConfig '3', accepted a mapping of kind,",
        ),
    ],
)
def test_a_bad_override_field_is_named_with_its_section_and_what_is_accepted(
    override: str, message: str
) -> None:
    with pytest.raises(TaskError) as error:
        load_scenario("press_auto_reset", override)
    text = str(error.value)
    assert f"press_auto_reset.yaml (override {override!r}): {message}" in text, text
    assert text.endswith("YAML needs a space after each colon (key: value)") == (
        "robot_ip:1" in override
    ), text
    assert "\n" not in text


def test_the_shipped_scenarios_fit_their_schema_as_the_error_walk_reads_it() -> None:
    # The walk that names a bad field must not find one in a good file (Optional fields, the
    # tagged F/T union, numbers written as strings such as 1e-3).
    for path in sorted([*SCENARIOS_DIR.glob("*.yaml"), *BASES_DIR.glob("*.yaml")]):
        assert schema_problem(Scenario, path.read_text()) is None, path
    optional = "{hardware_interface: {stale_cycles: null, safety: {workspace_center: null}}}"
    assert schema_problem(Scenario, "{plant_config: {time_step: 1e-3}}") is None
    assert schema_problem(Scenario, optional) is None
    assert schema_problem(Scenario, "{hardware_interface: {stale_cycles: 1.5x}}") == (
        "hardware_interface.stale_cycles: got '1.5x', accepted an integer or null"
    )


@pytest.mark.parametrize(
    ("override", "message"),
    [
        (
            "{hardware_interface: {controller_rate_hz: 100}}",
            "hardware_interface.controller_rate_hz",
        ),
        (
            "{hardware_interface: {ft_source: !AtiNetFtConfig {port: 0}}}",
            "hardware_interface.ft_source.port = 0; accepted: an int 1-65535",
        ),
        (
            "{hardware_interface: {safety: {stale_cycles_allowed: 2}}}",
            "safety.stale_cycles_allowed",
        ),
    ],
)
def test_the_hardware_section_is_checked_in_a_simulation_run_too(override: str, message: str):
    """`hardware: false` (the default): a typo there fails now, not on the robot's day."""
    with pytest.raises(TaskError) as error:
        load_scenario("press_auto_reset", override)
    assert message in str(error.value), error.value
    # Its fit with the control period is the robot's alone: 500 Hz at 8 ms simulates.
    assert not load_scenario(
        "press_auto_reset", "{hardware_interface: {controller_rate_hz: 500}}"
    ).hardware


def test_a_scenario_path_without_a_yaml_suffix_is_refused_not_looked_up(tmp_path: Path) -> None:
    # It used to become "<path>.yaml: scenario file not found", a file the user never named.
    mine = tmp_path / "mine"
    mine.write_text((SCENARIOS_DIR / "press_auto_reset.yaml").read_text())
    for path in (mine, tmp_path / "absent"):
        with pytest.raises(TaskError) as error:
            load_scenario(path)
        assert str(error.value).startswith(f"{path}: not a .yaml or .yml file"), error.value


def test_a_scenario_file_that_is_not_text_is_one_line(tmp_path: Path) -> None:
    path = tmp_path / "binary.yaml"
    path.write_bytes(bytes(range(256)))
    with pytest.raises(TaskError) as error:
        load_scenario(path)
    assert str(error.value).startswith(f"{path}: ") and "\n" not in str(error.value)


def test_an_unknown_field_in_a_scenario_file_is_named_too(tmp_path: Path) -> None:
    path = tmp_path / "mine.yaml"
    text = (BASES_DIR / "station.yaml").read_text()
    path.write_text(text.replace("control_period_s:", "control_period:", 1))
    with pytest.raises(TaskError) as error:
        load_scenario(path)
    assert str(error.value).startswith(f"{path}: control_period: unknown field; accepted: task,")


#: What each task's file holds of its own over the station it extends (bases/station.yaml).
OWN_FIELDS = {
    "press_auto_reset": {},
    "press_estop": {},
    "twist_gear_knob": {"max_joint_speed": 3.0},
    "reset_estop": {"max_joint_speed": 2.0},
}


@pytest.mark.parametrize("task", sorted(OWN_FIELDS))
def test_a_task_s_scenario_is_the_shared_station_with_its_own_fields(task: str, tmp_path: Path):
    """One station file for the four tasks; a task file's copy elsewhere still finds it."""
    scenario = load_scenario(task)
    station = load_scenario(BASES_DIR / "station.yaml")
    safety = dataclasses.replace(station.hardware_interface.safety, **OWN_FIELDS[task])
    hardware = dataclasses.replace(station.hardware_interface, safety=safety)
    expected = dataclasses.replace(station, task=task, hardware_interface=hardware)
    assert dump_scenario(scenario) == dump_scenario(expected)
    assert scenario.base == ""  # resolved
    copy = tmp_path / "copy.yaml"
    copy.write_text((SCENARIOS_DIR / f"{task}.yaml").read_text())
    assert dump_scenario(load_scenario(copy)) == dump_scenario(scenario)


def test_a_scenario_file_extends_a_base_by_its_path(tmp_path: Path) -> None:
    """A rig's own station (its robot's address) under a task file of its own."""
    text = (BASES_DIR / "station.yaml").read_text()
    (tmp_path / "rig").mkdir()
    (tmp_path / "rig" / "my_station.yaml").write_text(
        text.replace("robot_ip: 127.0.0.1", "robot_ip: 127.0.0.2", 1)
    )
    mine = tmp_path / "knob.yaml"
    mine.write_text("base: rig/my_station.yaml\ntask: twist_gear_knob\n")
    scenario = load_scenario(mine)
    assert scenario.task == "twist_gear_knob"
    assert scenario.hardware_interface.robot_ip == "127.0.0.2"
    assert scenario.control_period_s == load_scenario("twist_gear_knob").control_period_s


@pytest.mark.parametrize(
    ("files", "message"),
    [
        ({"a.yaml": "base: nowhere\ntask: press_estop\n"}, "a.yaml: base: "),
        ({"a.yaml": "base: b.yaml\n", "b.yaml": "base: a.yaml\n"}, "(a cycle)"),
        ({"a.yaml": "base: b.yaml\n", "b.yaml": "control_period: 0.008\n"},
         "b.yaml: control_period: unknown field"),
    ],
)  # fmt: skip
def test_a_bad_base_is_one_line_naming_its_file(tmp_path: Path, files: dict, message: str):
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    with pytest.raises(TaskError) as error:
        load_scenario(tmp_path / "a.yaml")
    assert message in str(error.value) and "\n" not in str(error.value), error.value
    if "nowhere" in files["a.yaml"]:
        assert "accepted: a name in" in str(error.value) and "(station)" in str(error.value)


def test_an_override_cannot_name_a_base() -> None:
    with pytest.raises(TaskError, match="base: only in a scenario file"):
        load_scenario("press_auto_reset", "{base: station}")


def test_an_ft_source_override_keeps_its_kind_unless_it_names_another() -> None:
    ati = load_scenario(
        "press_auto_reset",
        "{hardware_interface: {ft_source: !AtiNetFtConfig {counts_per_force: 1000.0}}}",
    )
    widened = apply_overrides(ati, "{hardware_interface: {ft_source: !AtiNetFtConfig {port: 1}}}")
    source = widened.hardware_interface.ft_source
    assert (source.kind, source.port, source.counts_per_force) == ("ati_netft", 1, 1000.0)
    opto = apply_overrides(ati, "{hardware_interface: {ft_source: !OptoForceEthernetConfig {}}}")
    assert opto.hardware_interface.ft_source.kind == "optoforce_ethernet"
    # Untagged: yaml_load_typed would read it as a default OptoForce; refused, in one line.
    with pytest.raises(TaskError) as error:
        apply_overrides(ati, "{hardware_interface: {ft_source: {stale_after_s: 0.05}}}")
    message = str(error.value)
    assert "hardware_interface.ft_source" in message and "!AtiNetFtConfig" in message, message
    assert "\n" not in message
    # An untagged mapping on the first variant's own kind merges, as before.
    shipped = load_scenario("press_auto_reset", "{hardware_interface: {ft_source: {port: 2}}}")
    assert shipped.hardware_interface.ft_source.port == 2
    with pytest.raises(TaskError, match="task: got 'juggle', accepted press_auto_reset"):
        validate_scenario(Scenario(task="juggle"), "cli")


def test_the_plant_sensor_and_visualization_sections_reach_the_station() -> None:
    # The sections are Drake's MultibodyPlantConfig and VisualizationConfig and the sensor's own
    # FtSensorConfig: what a file sets there is what the station builds.
    scenario = load_scenario(
        "press_auto_reset",
        "{plant_config: {time_step: 0.002}, ft_sensor: {sample_period_s: 0.004},"
        " visualization: {publish_contacts: false, publish_period: 0.05}}",
    )
    meshcat = Meshcat()  # serves on localhost only
    station = build_sim_station(scenario, meshcat)
    assert station.plant.time_step() == 0.002
    assert station.sensor.GetUniquePeriodicDiscreteUpdateAttribute().period_sec() == 0.004
    names = {system.get_name() for system in station.diagram.GetSystems()}
    assert "meshcat_visualizer(illustration)" in names
    assert not any("contact" in name for name in names)  # publish_contacts: false
    assert not any("lcm" in name.lower() for name in names)  # Meshcat only
    shown = build_sim_station(load_scenario("press_auto_reset"), meshcat)
    assert any("contact" in s.get_name() for s in shown.diagram.GetSystems())
    assert load_scenario("press_auto_reset") == load_scenario("press_auto_reset")
    assert load_scenario("press_auto_reset") != scenario


# ---------------------------------------------------------------------------------------------
# The port contract and a smoke run
# ---------------------------------------------------------------------------------------------


def test_port_contract_names_and_sizes() -> None:
    diagram = MakeStation(load_scenario("press_auto_reset"))
    inputs = {diagram.get_input_port(i).get_name(): diagram.get_input_port(i)
              for i in range(diagram.num_input_ports())}  # fmt: skip
    assert list(inputs) == ["ur5.position"] and inputs["ur5.position"].size() == 6
    outputs = {diagram.get_output_port(i).get_name(): diagram.get_output_port(i)
               for i in range(diagram.num_output_ports())}  # fmt: skip
    sizes = {
        "ur5.position_measured": 6,
        "ur5.velocity_estimated": 6,
        "ur5.state_estimated": 12,
        "ft.wrench": 6,
        "station.status": ss.STATUS_SIZE,  # the hardware interface's width and layout
        "switch_state": 5,
        "switch_positions": 5,
    }
    for name, size in sizes.items():
        assert outputs[name].size() == size, name
    for name in ("contact_results", "query_object", "body_poses"):
        assert name in outputs


def test_smoke_run_holds_the_start_pose() -> None:
    station = build_sim_station(load_scenario("press_auto_reset"))
    simulator = Simulator(station.diagram)
    context = simulator.get_mutable_context()
    station.reset(context)
    station.diagram.GetInputPort("ur5.position").FixValue(context, station.q_start)
    simulator.AdvanceTo(0.2)
    q = station.diagram.GetOutputPort("ur5.position_measured").Eval(context)
    np.testing.assert_allclose(q, station.q_start, atol=2e-4)  # gravity fed forward: no sag
    wrench = station.diagram.GetOutputPort("ft.wrench").Eval(context)
    assert np.all(np.isfinite(wrench)) and np.abs(wrench[:3]).max() < 0.5  # noise σ 0.05 N
    np.testing.assert_array_equal(station.diagram.GetOutputPort("station.status").Eval(context), 0)
    np.testing.assert_array_equal(station.diagram.GetOutputPort("switch_state").Eval(context), 0)


# ---------------------------------------------------------------------------------------------
# The four operations, scripted (no learning, no admittance) through the task-axis adapter
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def scripted() -> dict[str, dict[str, np.ndarray]]:
    logs = {}
    for task in TASKS:
        scenario = load_scenario(task)
        logs[task] = run_scripted(scenario, stroke_samples(task_stroke(scenario), 0.008))
    return logs


def test_button_is_pressed_then_released(scripted: dict) -> None:
    state = scripted["press_auto_reset"]["switch_state"]
    assert state[0, BUTTON_1] == 0 and state[:, BUTTON_1].max() == 1
    assert state[-1, BUTTON_1] == 0  # momentary: back up once the tool has left
    f = scripted["press_auto_reset"]["measured"][:, 2]
    assert f.min() < -3.5  # the spring's ~4 N at the NO point, pushing back: f < 0


def test_knob_is_turned_from_0_to_1(scripted: dict) -> None:
    state = scripted["twist_gear_knob"]["switch_state"]
    positions = scripted["twist_gear_knob"]["switch_positions"]
    assert state[0, KNOB] == 0 and state[-1, KNOB] == 1
    assert positions[-1, 2] == pytest.approx(math.pi / 2, abs=0.01)  # stays put at its stop
    assert scripted["twist_gear_knob"]["measured"][:, 2].min() < -0.1  # the detent resisted


def test_estop_is_pressed_and_latched(scripted: dict) -> None:
    state = scripted["press_estop"]["switch_state"]
    assert state[0, ESTOP_LATCHED] == 0 and state[-1, ESTOP_LATCHED] == 1
    assert scripted["press_estop"]["measured"][-1, 1] < 0.0  # the tool has left the head


def test_latched_estop_is_twisted_and_released(scripted: dict) -> None:
    state = scripted["reset_estop"]["switch_state"]
    assert state[0, ESTOP_LATCHED] == 1
    assert state[-1, ESTOP_LATCHED] == 0 and state[-1, LATCH_STATE] == 2  # released


@pytest.mark.parametrize(
    "task,override",
    [
        ("press_estop", "{geometry: {estop_press_depth_m: 0.008}}"),
        ("reset_estop", "{geometry: {estop_reset_press_depth_m: 0.004}}"),
    ],
)
def test_estop_operations_with_the_datasheet_preset(task: str, override: str) -> None:
    # 44 N to latch and 0.16 N·m to reset: deeper presses (scenario geometry) do both.
    datasheet = "{switch_preset: datasheet, cap_pad_mesh_resolution_hint_m: 0.002}"
    scenario = apply_overrides(load_scenario(task, datasheet), override)
    logs = run_scripted(scenario, stroke_samples(task_stroke(scenario), 0.008))
    state = logs["switch_state"]
    latched_at_end = 1 if task == "press_estop" else 0
    assert state[0, ESTOP_LATCHED] == 1 - latched_at_end
    assert state[-1, ESTOP_LATCHED] == latched_at_end
    if task == "press_estop":
        # The tool has left: the latched head rests on its catch. (Without the preset's push
        # damping it went round a numerical cycle 1.8-3.7 mm deep at the 4 ms plant step.)
        depth = logs["switch_positions"][-25:, 3]
        assert np.abs(depth - estop_preset(DATASHEET).latched_depth_m).max() < 0.05e-3, depth


def test_references_in_task_axis_coordinates() -> None:
    scenario = load_scenario("press_auto_reset")
    law = station_task_reference(scenario, "law")
    probe = station_task_reference(scenario, "probe")
    for table in (law, probe):
        assert table.shape[1] == 4 and table[0, 0] == 0.0 and table[-1, 0] == pytest.approx(2.0)
        np.testing.assert_allclose(table[:, 2], law[:, 2])  # the same stroke x(t)
        assert table[0, 2] == -scenario.geometry.start_gap_m  # starts before contact
        assert table[:, 3].min() < -3.0  # the button pushes back while pressed: f < 0
        assert abs(table[0, 3]) < 0.2 and abs(table[-1, 3]) < 0.2  # free at both ends
    # v is the rate of x (minimum-jerk segments, sampled at the control period).
    np.testing.assert_allclose(np.gradient(law[:, 2], law[:, 0]), law[:, 1], atol=2e-4)


# ---------------------------------------------------------------------------------------------
# The admittance loop on the station
# ---------------------------------------------------------------------------------------------


def _hold_phase(rig, episode) -> np.ndarray:
    t = np.arange(len(episode.command)) * rig.control_period_s
    return (t > 1.0) & (t < 1.2)  # the bottom of the press stroke (STROKES)


def test_admittance_backs_off_when_the_force_exceeds_the_reference() -> None:
    # A leading servo, so that Table I gains reach the bottom of the stroke at all.
    scenario = load_scenario("press_auto_reset", QUIET)
    scenario.servo.velocity_lead_s = scenario.servo.lookahead_time_constant_s
    dt = scenario.control_period_s
    table = station_task_reference(scenario, "law")
    n = int(round(table[-1, 0] / dt))
    law = reference_samples(table, dt, n)
    soft = law.copy()
    soft[:, 2] = 0.0  # ask for no force at all: anything the button pushes back is too much
    u0 = load_task("press_auto_reset").u0
    results = {}
    for name, reference in (("law", law), ("soft", soft)):
        rig = build_station_rig(scenario, "admittance", reference, u0)
        episode = IterationRunner(rig).run_episode(0)
        hold = _hold_phase(rig, episode)
        results[name] = (episode.command[hold, 0].mean(), episode.measured[hold, 2].mean())
        x_r = episode.reference[hold, 1].mean()
    (x_law, f_law), (x_soft, f_soft) = results["law"], results["soft"]
    # Without a force reference the excess force makes the command retreat from x_r...
    assert x_soft < x_r - 0.8e-3, (x_soft, x_r)
    assert x_soft < x_law - 0.5e-3, (x_soft, x_law)
    # ...and the tool pushes less hard (f < 0 while pressing).
    assert f_law < f_soft < 0.0, (f_law, f_soft)


def _law_rig(task: str, method: str) -> tuple[StationRig, np.ndarray]:
    """The station rig of `task` and `method` on the admittance law's reference."""
    scenario = load_scenario(task)
    dt = scenario.control_period_s
    table = station_task_reference(scenario, "law")
    reference = reference_samples(table, dt, int(round(table[-1, 0] / dt)))
    return build_station_rig(scenario, method, reference, load_task(task).u0), reference


def test_a_start_pose_scatter_starts_each_trial_off_the_start_pose_and_repeatably() -> None:
    """start_pose_scatter_rad: trial k's arm starts at q_start + its own draw (the same draw
    every run; none at 0), and the command path is primed at q_start, as after a homing move
    that stops a little off."""
    sigma = 1e-4
    override = f"{{start_pose_scatter_rad: {sigma}}}"
    scattered = build_sim_station(load_scenario("reset_estop", override))
    exact = build_sim_station(load_scenario("reset_estop"))
    offsets = np.array([scattered.start_pose(k) - scattered.q_start for k in range(200)])
    assert np.all(offsets[0] != offsets[1])
    np.testing.assert_array_equal(offsets[3], scattered.start_pose(3) - scattered.q_start)
    assert 0.8 * sigma < offsets.std() < 1.2 * sigma and abs(offsets.mean()) < 0.2 * sigma
    np.testing.assert_array_equal(exact.start_pose(5), exact.q_start)
    root = scattered.diagram.CreateDefaultContext()
    scattered.reset(root, 7)
    plant_context = scattered.plant.GetMyContextFromRoot(root)
    q = scattered.plant.GetPositions(plant_context, scattered.ur5)
    np.testing.assert_array_equal(q, scattered.start_pose(7))
    with pytest.raises(TaskError, match="start_pose_scatter_rad: got -0.1, accepted"):
        load_scenario("reset_estop", "{start_pose_scatter_rad: -0.1}")


def test_one_learning_iteration_on_the_station_rig() -> None:
    rig, reference = _law_rig("press_auto_reset", "admittance")
    result = IterationRunner(rig).run(1)
    assert not result.diverged and result.aborted == []
    assert np.isfinite(result.rmse["position"][0]) and np.isfinite(result.rmse["force"][0])
    # Table I gains barely follow a lagging servo (the paper's law re-bases every command on
    # the measured position), but the tool stays within the stroke's few millimetres.
    assert result.rmse["position"][0] < 5e-3
    episode = result.last
    assert episode.measured.shape == (len(reference), 3)
    assert episode_rmse(episode)["force"] == pytest.approx(result.rmse["force"][0])


def test_the_controllers_read_the_plant_at_the_tick_as_logged(monkeypatch) -> None:
    """The admittance acts on the measurement the loggers record at the same tick: one
    evaluation per tick. (With Drake's sampled plant ports the plant's step ran first, as an
    unrestricted update: the admittance read the arm 4 ms on, and every tick measured twice.)"""
    import systems.task_axis as task_axis

    values_at: dict[float, list[np.ndarray]] = {}
    calc = task_axis.TaskAxisMeasurement._calc

    def recording_calc(self, context, output) -> None:
        calc(self, context, output)
        values_at.setdefault(round(context.get_time(), 9), []).append(output.CopyToVector())

    monkeypatch.setattr(task_axis.TaskAxisMeasurement, "_calc", recording_calc)
    rig, reference = _law_rig("press_auto_reset", "admittance")
    episode = IterationRunner(rig).run_episode(0)
    ticks = sorted(values_at)
    assert len(ticks) == len(reference) and all(len(values_at[t]) == 1 for t in ticks)
    np.testing.assert_array_equal(np.array([values_at[t][0] for t in ticks]), episode.measured)


def test_every_episode_starts_from_the_same_state() -> None:
    # Assumption 1: the same iteration replays exactly (noise included); the learner is kept.
    rig, _ = _law_rig("reset_estop", "ilc_mbk")
    runner = IterationRunner(rig)
    first = runner.run_episode(3).measured.copy()
    again = runner.run_episode(3).measured.copy()
    np.testing.assert_array_equal(first, again)
    assert abs(first[0, 1]) < 1e-5  # engaged, at 0 rotation
    fourth = runner.run_episode(4).measured.copy()
    assert not np.array_equal(first[:, 2], fourth[:, 2])  # a fresh noise draw
    np.testing.assert_allclose(first[:, 1], fourth[:, 1], atol=0.01)  # same motion otherwise
    first = runner.run_episode(3)
    rig.learner.learn(runner.learner_context, first)
    learned = rig.learner.snapshot(runner.learner_context)
    state = rig.station.diagram.GetOutputPort("switch_state")
    context = rig.station.diagram.GetMyContextFromRoot(runner.context)
    mechanics = rig.station.mechanics
    mechanics.set_estop_latched(mechanics.GetMyMutableContextFromRoot(runner.context), False)
    assert state.Eval(context)[ESTOP_LATCHED] == 0  # as if an episode had released it...
    rig.start_episode(runner.context, 4)
    assert state.Eval(context)[ESTOP_LATCHED] == 1  # ...latched again for the next one
    after = rig.learner.snapshot(runner.learner_context)
    np.testing.assert_array_equal(learned[0].parameters, after[0].parameters)


@pytest.mark.parametrize("task", ["reset_estop", "twist_gear_knob"])
def test_the_prior_start_keeps_its_gain_and_starts_the_feedforward_at_once(task) -> None:
    """On the station the trials leave many servos plausible (it is not a first-order lag); the
    prior's gain, which ran, is kept when the identified servo says it is not near its ceiling
    and the design is predicted no better. The rotations' first trial cannot tell a servo
    inside the prior's range from a slow one with a velocity lead (their replays tie): the
    prior decides, the first trial confirms it, and the feed-forward starts from trial 2 — not
    after a repeat of trial 1."""
    result = run_job(station_job(*resolve_scenario(task), "sg_ilc_prior", 4))
    assert not result.diverged
    assert any("kept the running gain" in event for event in result.learner["events"])
    position, force = result.rmse["position"], result.rmse["force"]
    # The e-stop reset's torque sits at its noise floor: its steps start at half the gain.
    assert position[1] < (0.5 if task == "twist_gear_knob" else 0.7) * position[0], position
    assert result.learner["applied_K"] == result.learner["prior_K"]
    assert max(force) <= 1.05 * force[0], force
    assert position[-1] < position[0], position


@pytest.mark.parametrize("member", ["nominal", "servo_gains_x2"])
def test_the_e_stop_reset_s_noise_bound_torque_is_not_traded_for_its_twist(member):
    """The reset's first-trial torque error is half the sensor's noise: what is left of it to
    1.05x lies within three noise spreads of a repeat, and the model's torque prediction
    cannot be told from the noise. Its feed-forward steps start at half the gain, and the first
    whose torque runs above its prediction by more than a noise spread ends the feed-forward,
    its schedule kept if it is the best: the twist is learned to 0.6x, no trial above 1.05x
    (the full first step ran 0.20x / 1.09x on the nominal station, 1.15x with the servo
    gains x2, past the latch's breakaway; its repeats up to 1.20x)."""
    override = load_family("station").overrides[member]
    result = run_job(station_job(*resolve_scenario("reset_estop", override), "sg_ilc_prior", 6))
    events = result.learner["events"]
    assert any("lies within its noise" in event for event in events), events
    position, force = result.rmse["position"], result.rmse["force"]
    assert max(force) <= 1.05 * force[0], force
    assert max(position) <= position[0] and position[-1] < 0.7 * position[0], position


def test_no_feed_forward_step_where_a_noise_bound_torque_chatters_at_rest(tmp_path: Path):
    """With 20 ms of command smoothing and that robot's own demonstration as the reference, the
    e-stop reset's torque is noise-bound and the tool's rest on the head before the turn
    chatters: the first feed-forward step, predicted at 0.98x the first trial's torque, ran at
    1.45x (the binned force-position map cannot see the resting contact). No step is run
    there: the next trial repeats the first schedule, its torque within its noise."""
    from apps import record_reference

    override = "{servo: {lookahead_time_constant_s: 0.02}}"
    reference = tmp_path / "reset_reference.csv"
    argv = ["--scenario", "reset_estop", "--override", override, "--out", str(reference),
            "--repeats", "4"]  # fmt: skip
    assert record_reference.main(argv) == 0
    scenario, source = resolve_scenario("reset_estop", override)
    job = station_job(scenario, source, "sg_ilc_prior", 2, reference=str(reference))
    result = run_job(job)
    events = result.learner["events"]
    assert any("lies within its noise" in event for event in events), events
    assert any("chatters at rest" in event for event in events), events
    position, force = result.rmse["position"], result.rmse["force"]
    assert position[1] == pytest.approx(position[0], rel=1e-4), position  # the same schedule
    assert force[1] <= 1.05 * force[0], force


@pytest.mark.parametrize("task", ["press_auto_reset", "press_estop"])
def test_sg_ilc_prior_cuts_a_gain_whose_loop_ran_unstable(task):
    """With 20 ms of command smoothing the arm's PD servo shows through (a servo outside the
    first-order family the prior's gain was designed for): at the prior's gain the presses'
    loop runs unstable, an oscillation that grows through the trial to about 1 mm at its end.
    The learner sees it in the trial, whatever its servo model says, runs the next trial at
    0.6x the gain, never above it, and learns the position from there (before, it kept the
    unstable loop for every trial, the position error at its first trial's)."""
    override = "{servo: {lookahead_time_constant_s: 0.02}}"
    scenario, source = resolve_scenario(task, override)
    result = run_job(station_job(scenario, source, "sg_ilc_prior", 5))
    events = result.learner["events"]
    assert any("the loop ran unstable" in event for event in events), events
    assert result.oscillating == [0]  # the prior's trial, and none at the cut gain
    position, force = result.rmse["position"], result.rmse["force"]
    assert position[-1] < 0.1 * position[0], position
    assert max(force) <= 1.05 * force[0] and max(position) <= position[0], (position, force)


def test_sg_ilc_prior_takes_no_second_step_where_its_first_ran_above_its_prediction():
    """With 20 ms of command smoothing the knob's first feed-forward step runs its torque
    above what the model predicted; a second full step, which the model alone put just under
    the guard's level, ran at twice the first trial's torque. With the first step's miss per
    unit of change added, the second step is a short one, and it pays."""
    override = "{servo: {lookahead_time_constant_s: 0.02}}"
    scenario, source = resolve_scenario("twist_gear_knob", override)
    result = run_job(station_job(scenario, source, "sg_ilc_prior", 3))
    position, force = result.rmse["position"], result.rmse["force"]
    assert position[1] < 0.5 * position[0], position  # the first step paid
    assert position[2] < position[1], position  # and so did the second
    assert max(force) <= 1.05 * force[0] and max(position) <= position[0], (position, force)


def test_the_ur5_meshes_follow_our_links_at_every_joint_angle() -> None:
    # The meshes are posed once, at q = 0, in our DH link frames; they follow the arm only if
    # ur_description and our model agree at every q (the same joint zero and axes).
    from station.geometry import PACKAGE_XML, UR5_URL
    from station.ur5_meshes import URDF_BASE, link_meshes, share_dir, ur_description_plant

    share = share_dir()
    assert share is not None, "the `visual` extra (example-robot-data) is part of the test install"
    meshes = link_meshes(str(PACKAGE_XML), UR5_URL)
    assert len(meshes) == 7 and all(Path(path).is_file() for _, _, path in meshes)
    theirs, model, shapes = ur_description_plant(share)
    ours, _, _ = make_controller_plant()
    their_context, our_context = theirs.CreateDefaultContext(), ours.CreateDefaultContext()
    rng = np.random.default_rng(7)
    for _ in range(5):
        q = rng.uniform(-np.pi, np.pi, 6)
        theirs.SetPositions(their_context, model, q)
        ours.SetPositions(our_context, ours.GetModelInstanceByName("ur5"), q)
        X_WB = theirs.GetFrameByName(URDF_BASE, model).CalcPoseInWorld(their_context)
        for link, X_LG, _ in meshes:
            X_BL = X_WB.InvertAndCompose(
                theirs.GetBodyByName(link, model).body_frame().CalcPoseInWorld(their_context)
            )
            expected = X_BL @ shapes[link][0]
            got = ours.GetBodyByName(link).body_frame().CalcPoseInWorld(our_context) @ X_LG
            assert np.allclose(got.GetAsMatrix4(), expected.GetAsMatrix4(), atol=1e-9), link


def test_the_station_draws_the_ur5_meshes_and_keeps_its_collision_cylinders() -> None:
    station = build_sim_station(load_scenario("press_auto_reset"))
    inspector = station.scene_graph.model_inspector()
    frames = [station.plant.GetBodyFrameIdOrThrow(b)
              for b in station.plant.GetBodyIndices(station.ur5)]  # fmt: skip

    def shapes(role: Role) -> list[str]:
        return sorted(type(inspector.GetShape(g)).__name__ for f in frames
                      for g in inspector.GetGeometries(f, role))  # fmt: skip

    assert shapes(Role.kIllustration) == ["Mesh"] * 7
    assert shapes(Role.kProximity) and set(shapes(Role.kProximity)) == {"Cylinder"}


def test_a_scenario_pickles_as_what_it_says() -> None:
    import pickle

    scenario = load_scenario("press_estop", "{plant_config: {time_step: 0.002}}")
    again = pickle.loads(pickle.dumps(scenario))
    assert again == scenario and again.plant_config.time_step == 0.002
    assert again.visualization.publish_period == scenario.visualization.publish_period


def test_the_station_rig_executes_a_tick_s_command_from_the_next_tick_and_logs_what_it_read() -> (
    None
):
    """The loop's timing is the robot's (emulator/controller.py): the joint command computed at
    tick k moves the arm from tick k + 1 on (a UR executes a servoJ from its next cycle), and
    the measurement logged at tick k is the one the controllers read at tick k (the arm before
    the plant's step of that instant), starting with the episode's first tick."""
    scenario = load_scenario("press_auto_reset")
    dt = scenario.control_period_s
    samples = stroke_samples(task_stroke(scenario), dt)
    rig = build_scripted_rig(scenario, samples)
    simulator = Simulator(rig.diagram)
    root = simulator.get_mutable_context()
    rig.start_episode(root)
    simulator.Initialize()
    adapter_command = rig.adapter.GetOutputPort("ur5.position")
    measured = rig.adapter.GetOutputPort("measured")
    seen = []
    for k in range(1, 60):
        simulator.AdvanceTo((k - 0.5) * dt)  # inside tick k - 1's period, its updates applied
        executed = rig.command_cycle.output.Eval(rig.command_cycle.hold.GetMyContextFromRoot(root))
        computed = adapter_command.Eval(rig.adapter.GetMyContextFromRoot(root))
        seen.append((executed.copy(), computed.copy()))
        simulator.AdvanceTo(k * dt)  # tick k's updates are pending: the arm as tick k reads it
        if k == 30:
            read_at_tick = measured.Eval(rig.adapter.GetMyContextFromRoot(root)).copy()
    for (executed, _), (_, computed_before) in zip(seen[1:], seen[:-1], strict=True):
        np.testing.assert_array_equal(executed, computed_before)  # one tick later, unchanged
    assert any(np.any(c != seen[0][1]) for _, c in seen)  # the stroke did move the command
    simulator.AdvanceTo(rig.duration_s)
    log = rig.loggers["measured"].FindLog(root).data().T
    np.testing.assert_array_equal(log[30], read_at_tick)
    np.testing.assert_allclose(log[0, 1], -scenario.geometry.start_gap_m, atol=1e-6)
