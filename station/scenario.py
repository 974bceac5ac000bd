"""Scenario: everything that configures one station run, loaded from YAML and validated.

One `Scenario` dataclass (the pattern of Drake's examples/hardware_sim): the task and the device
and tool end it uses, the control period, the plant (Drake's `MultibodyPlantConfig`), the switch
preset, the F/T sensor model (systems/ft_sensor.py's `FtSensorConfig`), the UR5 servo gains, the
learner, visualisation (Drake's `VisualizationConfig`), each section checked by its own rules
(`plant_problem`, `visualization_problem`, `FtSensorConfig.validate`), and the one switch
between the simulated station and the real arm: `hardware: bool`, with the arm's connection in
`hardware_interface` (station/hardware/config.py's HardwareConfig: robot address, controller
rate, F/T source, safety limits, calibration; checked on every run, and when `hardware` is
true its controller rate must also match `control_period_s`; apps take `--hardware` for
`hardware: true`). Files live in
`station/scenarios/<task>.yaml`; a command-line YAML string may override any field
(`apply_overrides`). Every problem raises TaskError '<file>: <field>: <what is accepted>'.
"""

# No `from __future__ import annotations` here: yaml_load_typed needs real field types.
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed
from pydrake.multibody.plant import MultibodyPlantConfig
from pydrake.visualization import VisualizationConfig

from station.hardware.config import (
    SELF_PACING_ACCEPTED,
    SELF_PACING_MODES,
    HardwareConfig,
    HardwareConfigError,
    describe_yaml_error,
    validate_hardware_config,
)
from station.tasks import TaskError, named_or_path, shipped_names
from station.yaml_errors import YAML_ERRORS, load_typed
from systems.ft_sensor import FtSensorConfig
from systems.learners.registry import METHODS
from systems.switch_laws import PRESETS

SCENARIOS_DIR = Path(__file__).resolve().parent / "scenarios"
#: The scenario files a task's file may extend by name (`base:`).
BASES_DIR = SCENARIOS_DIR / "bases"

#: The station's tasks, and the switch-box device and tool end each one uses by default.
TASK_DEVICES = {
    "press_auto_reset": ("button_1", "push"),
    "twist_gear_knob": ("knob", "knob"),
    "press_estop": ("estop", "cap"),
    "reset_estop": ("estop", "cap"),
}
#: Which devices and tool ends fit each task (the buttons are interchangeable).
ACCEPTED_DEVICES = {
    "press_auto_reset": ("button_1", "button_2"),
    "twist_gear_knob": ("knob",),
    "press_estop": ("estop",),
    "reset_estop": ("estop",),
}
TOOL_ENDS = ("push", "knob", "cap")
CONTACT_MODELS = ("hydroelastic_with_fallback", "hydroelastic", "point")
#: SAP-family discrete solvers only: the UR5's PD-controlled actuators need one (not TAMSI).
CONTACT_APPROXIMATIONS = ("sap", "similar", "lagged")
N_JOINTS = 6


def _station_sensor() -> FtSensorConfig:
    """The station's sensor: an OptoForce-like one (PHYSICAL_DATA.md "F/T sensor") sampled at
    the control period."""
    return FtSensorConfig(
        sample_period_s=0.008, force_noise_std_N=0.05, torque_noise_std_Nm=0.001,
        lowpass_cutoff_hz=40.0,
    )  # fmt: skip


def _station_plant() -> MultibodyPlantConfig:
    """Drake's plant config with the station's settings: hydroelastic contact with SAP, and
    unsampled output ports (the controllers and the F/T model read the plant at a tick before
    its step at that time, as a real controller reads the arm, and once: sampled ports make the
    step an unrestricted update that precedes the controllers' discrete updates, so every tick
    evaluated their measurement twice, before and after it)."""
    return MultibodyPlantConfig(
        time_step=0.004,
        contact_model="hydroelastic_with_fallback",
        discrete_contact_approximation="sap",
        use_sampled_output_ports=False,
    )


def _station_visualization() -> VisualizationConfig:
    """Drake's visualization config as the station uses it: Meshcat only (no LCM), the
    illustration and the contact forces; enable_meshcat_creation is run_task's switch to start
    a live Meshcat for the run (as its --meshcat)."""
    return VisualizationConfig(
        publish_period=0.032,
        publish_proximity=False,
        publish_inertia=False,
        enable_meshcat_creation=False,
    )


@dataclass
class ServoGains:
    """The position servo: joint PD gains (N·m/rad, N·m·s/rad), shoulder_pan..wrist_3, the
    gravity feed-forward, and the time constant of the command smoothing (servoJ's lookahead)."""

    kp: list[float] = field(default_factory=lambda: [8000.0, 8000.0, 4000.0, 800.0, 800.0, 800.0])
    kd: list[float] = field(default_factory=lambda: [400.0, 400.0, 200.0, 16.0, 16.0, 16.0])
    gravity_compensation: bool = True
    lookahead_time_constant_s: float = 0.05
    # Aim the IK at x_c + v_c·lead. 0 by default: servoJ smooths but does not lead, and a lead
    # makes the station track Table I better than the real arm would.
    velocity_lead_s: float = 0.0
    # How the joint command follows the task-axis target: "path", looked up on the task axis's
    # joint path solved before the trials (systems/axis_path.py); "differential", Drake's
    # differential IK integrator solving a QP every tick.
    inverse_kinematics: str = "path"


#: servo.inverse_kinematics: the precomputed joint path, or differential IK every tick.
IK_MODES = ("path", "differential")


@dataclass
class SwitchBoxPlacement:
    """Pose of the switch box's `switch_box` frame in the world (= UR5 base) frame (m, deg).

    Default: on the table (the box's back on the UR5's base plane) 0.45 m in front of the arm's
    zero pose (the arm reaches along -x at q = 0) with its panel facing up, devices along y:
    every press is downwards, every twist about a vertical axis, all at comfortable angles.
    """

    xyz_m: list[float] = field(default_factory=lambda: [-0.45, 0.0, 0.0])
    rpy_deg: list[float] = field(default_factory=lambda: [0.0, -90.0, 0.0])


@dataclass
class TaskGeometry:
    """Where a task starts and how it engages, in the task-axis coordinates.

    start_gap_m: presses start this far before contact along the press axis.
    button_press_depth_m / estop_press_depth_m: how far past contact the reference stroke of a
        press goes (the tool and the arm give way by ~1 mm at the paper preset's forces; the
        datasheet preset's 44 N e-stop needs about 9 mm).
    knob_engage_clearance_m: gap left between the fork's slot floor and the knob bar's top.
    estop_reset_press_depth_m: constant axial depth of the cap into the latched head while
        twisting it (friction needs ~6 N of push for the paper preset's 0.05 N·m reset torque,
        ~19 N for the datasheet's 0.16 N·m).
    """

    start_gap_m: float = 0.002
    button_press_depth_m: float = 0.0045
    estop_press_depth_m: float = 0.0055
    knob_engage_clearance_m: float = 0.0005
    estop_reset_press_depth_m: float = 0.003


@dataclass
class Scenario:
    """One station run. `device` and `tool_end` default (empty) to the task's usual ones.

    Mesh hints (m): hydroelastic contact dominates the run time, so the switch parts' and the
    tool's meshes are coarsened (sim_station.coarsen_hydroelastic_meshes; 0 keeps the model's).
    The cap's 2 mm pads at the 3 mm hint hold the paper preset's forces, not the datasheet
    preset's 44 N to latch the e-stop: there use cap_pad_mesh_resolution_hint_m: 0.002, or the
    tool punches through the head (the loads each hint held: docs/station.md).

    start_pose_scatter_rad (simulation only): each trial's start pose off the task's by N(0, σ)
    rad per joint, drawn from (ft_sensor.noise_seed, the iteration): a real arm's homing does
    not return it exactly, and a contact that grips (the e-stop reset's cap on the head) is
    sensitive to that. 0 starts every trial exactly there.

    base (files only): the scenario file this one extends, by name in station/scenarios/bases/
    or by a path from this file's folder; its fields are the defaults of this file's. The
    shipped task files extend `station`. A loaded Scenario is resolved: its base is "".
    """

    task: str = "press_auto_reset"
    device: str = ""
    tool_end: str = ""
    control_period_s: float = 0.008
    plant_config: MultibodyPlantConfig = field(default_factory=_station_plant)
    switch_mesh_resolution_hint_m: float = 0.02
    tool_mesh_resolution_hint_m: float = 0.006
    cap_pad_mesh_resolution_hint_m: float = 0.003
    switch_preset: str = "paper"
    switch_box: SwitchBoxPlacement = field(default_factory=SwitchBoxPlacement)
    geometry: TaskGeometry = field(default_factory=TaskGeometry)
    ft_sensor: FtSensorConfig = field(default_factory=_station_sensor)
    servo: ServoGains = field(default_factory=ServoGains)
    learner: str = "admittance"
    visualization: VisualizationConfig = field(default_factory=_station_visualization)
    hardware: bool = False
    hardware_interface: HardwareConfig = field(default_factory=HardwareConfig)
    start_pose_scatter_rad: float = 0.0
    base: str = ""

    def __eq__(self, other: object) -> bool:
        # Drake's config structs compare by identity: compare what the scenario says instead.
        return isinstance(other, Scenario) and dump_scenario(self) == dump_scenario(other)

    def __reduce__(self) -> tuple:
        # Nor do they pickle: a Scenario crosses processes (a sweep's workers) as its YAML.
        return (_from_yaml, (dump_scenario(self),))

    @property
    def resolved_device(self) -> str:
        return self.device or TASK_DEVICES[self.task][0]

    @property
    def resolved_tool_end(self) -> str:
        return self.tool_end or TASK_DEVICES[self.task][1]


def _fail(source: str, field_name: str, problem: str) -> TaskError:
    return TaskError(f"{source}: {field_name}: {problem}")


def _is_multiple(period: float, step: float) -> bool:
    ratio = period / step
    return abs(ratio - round(ratio)) < 1e-6 and round(ratio) >= 1


def plant_problem(config: MultibodyPlantConfig) -> str | None:
    """'<field>: got ..., accepted ...' for the first setting of Drake's plant config that the
    station cannot run, or None."""
    step = config.time_step
    if not (math.isfinite(step) and 0.0 < step <= 0.004):
        # The switch springs are explicit forces, stable up to ~4 ms with the joints' implicit
        # damping (k dt² < 4 m + 2 c dt for the e-stop's stiff latched law;
        # systems/switch_laws.py).
        return f"time_step: got {step}, accepted (0, 0.004]"
    if config.contact_model not in CONTACT_MODELS:
        return f"contact_model: got {config.contact_model!r}, accepted {', '.join(CONTACT_MODELS)}"
    approximation = config.discrete_contact_approximation
    if approximation not in CONTACT_APPROXIMATIONS:
        accepted = ", ".join(CONTACT_APPROXIMATIONS)
        return f"discrete_contact_approximation: got {approximation!r}, accepted {accepted}"
    if config.use_sampled_output_ports:
        # See _station_plant: sampled ports make every tick read the plant twice.
        return "use_sampled_output_ports: got true, accepted false"
    return None


def visualization_problem(config: VisualizationConfig) -> str | None:
    """The first setting of Drake's visualization config that the station does not honour, or
    None: it publishes to Meshcat only."""
    if not (math.isfinite(config.publish_period) and config.publish_period > 0.0):
        return f"publish_period: got {config.publish_period}, accepted a finite number > 0"
    if config.lcm_bus != "default":
        return f"lcm_bus: got {config.lcm_bus!r}, accepted 'default' (the station has no LCM)"
    return None


def _validate_sections(s: Scenario, source: str) -> None:
    """Each section of a library's config checked by its own rules, named in the scenario."""
    problems = {
        "plant_config": plant_problem(s.plant_config),
        "visualization": visualization_problem(s.visualization),
    }
    try:
        s.ft_sensor.validate()
    except ValueError as error:
        problems["ft_sensor"] = str(error)
    for section, problem in problems.items():
        if problem:
            raise TaskError(f"{source}: {section}.{problem}")


def validate_scenario(s: Scenario, source: str = "<scenario>") -> Scenario:
    """Check every field; raises TaskError naming the source, the field and what is accepted."""
    if s.task not in TASK_DEVICES:
        raise _fail(source, "task", f"got {s.task!r}, accepted {', '.join(TASK_DEVICES)}")
    accepted = ACCEPTED_DEVICES[s.task]
    if s.resolved_device not in accepted:
        raise _fail(source, "device", f"got {s.device!r}, accepted {', '.join(accepted)}")
    if s.resolved_tool_end != TASK_DEVICES[s.task][1]:
        end = TASK_DEVICES[s.task][1]
        raise _fail(source, "tool_end", f"got {s.tool_end!r}, accepted {end!r} for {s.task}")
    _validate_sections(s, source)
    for name, value in (
        ("control_period_s", s.control_period_s),
        ("servo.lookahead_time_constant_s", s.servo.lookahead_time_constant_s),
    ):
        if not (math.isfinite(value) and value > 0.0):
            raise _fail(source, name, f"got {value}, accepted a finite number > 0")
    if not (math.isfinite(s.start_pose_scatter_rad) and 0.0 <= s.start_pose_scatter_rad <= 0.01):
        got = s.start_pose_scatter_rad
        raise _fail(source, "start_pose_scatter_rad", f"got {got}, accepted a number in [0, 0.01]")
    for name, period in (
        ("control_period_s", s.control_period_s),
        ("ft_sensor.sample_period_s", s.ft_sensor.sample_period_s),
    ):
        if not _is_multiple(period, s.plant_config.time_step):
            accepted = "a multiple of plant_config.time_step"
            raise _fail(source, name, f"got {period}, accepted {accepted}")
    if s.switch_preset not in PRESETS:
        raise _fail(source, "switch_preset", f"got {s.switch_preset!r}, accepted {PRESETS}")
    if s.servo.inverse_kinematics not in IK_MODES:
        raise _fail(
            source,
            "servo.inverse_kinematics",
            f"got {s.servo.inverse_kinematics!r}, accepted {', '.join(IK_MODES)}",
        )
    if s.learner not in METHODS:
        raise _fail(source, "learner", f"got {s.learner!r}, accepted {', '.join(METHODS)}")
    non_negative = {
        "switch_mesh_resolution_hint_m": s.switch_mesh_resolution_hint_m,
        "tool_mesh_resolution_hint_m": s.tool_mesh_resolution_hint_m,
        "cap_pad_mesh_resolution_hint_m": s.cap_pad_mesh_resolution_hint_m,
        "geometry.start_gap_m": s.geometry.start_gap_m,
        "geometry.button_press_depth_m": s.geometry.button_press_depth_m,
        "geometry.estop_press_depth_m": s.geometry.estop_press_depth_m,
        "geometry.knob_engage_clearance_m": s.geometry.knob_engage_clearance_m,
        "geometry.estop_reset_press_depth_m": s.geometry.estop_reset_press_depth_m,
    }
    for name, value in non_negative.items():
        if not (math.isfinite(value) and value >= 0.0):
            raise _fail(source, name, f"got {value}, accepted a finite number >= 0")
    for name, vector, size in (
        ("switch_box.xyz_m", s.switch_box.xyz_m, 3),
        ("switch_box.rpy_deg", s.switch_box.rpy_deg, 3),
        ("servo.kp", s.servo.kp, N_JOINTS),
        ("servo.kd", s.servo.kd, N_JOINTS),
    ):
        if len(vector) != size or not all(math.isfinite(v) for v in vector):
            raise _fail(source, name, f"got {vector}, accepted {size} finite numbers")
    if any(v <= 0.0 for v in s.servo.kp) or any(v < 0.0 for v in s.servo.kd):
        raise _fail(source, "servo", "accepted kp > 0 and kd >= 0 for every joint")
    _validate_hardware(s, source)
    return s


def _validate_hardware(s: Scenario, source: str) -> None:
    # The section's own fields are checked on every run (a typo in a scenario that is dry-run
    # in simulation would otherwise surface only on the robot's day), its fit with the
    # station's control period only when it is driven.
    try:
        validate_hardware_config(s.hardware_interface)
    except HardwareConfigError as error:
        # The config's messages name its fields "hardware.<field>": here they sit in
        # the scenario's hardware_interface section.
        text = str(error).removeprefix("hardware.")
        raise TaskError(f"{source}: hardware_interface.{text}") from None
    if not s.hardware:
        return
    rate = s.hardware_interface.controller_rate_hz
    if not math.isclose(1.0 / rate, s.control_period_s, rel_tol=1e-9):
        raise _fail(
            source,
            "hardware_interface.controller_rate_hz",
            f"got {rate:g} Hz with control_period_s {s.control_period_s:g} s; accepted the rate"
            " of one control period (125 Hz at 0.008 s, 500 Hz at 0.002 s)",
        )
    if s.hardware_interface.pacing not in SELF_PACING_MODES:
        raise _fail(
            source,
            "hardware_interface.pacing",
            f"got {s.hardware_interface.pacing!r}, accepted {SELF_PACING_ACCEPTED} (the"
            " runner's Simulator does not pace in real time)",
        )


def scenario_path(name_or_path: str | Path) -> Path:
    """A scenario file by task name (station/scenarios/<name>.yaml) or by path."""
    return named_or_path(name_or_path, SCENARIOS_DIR)


def load_scenario(name_or_path: str | Path, overrides: str = "") -> Scenario:
    """Load (with its base, if it names one), override (a YAML string, e.g.
    "{plant_config: {time_step: 0.001}}") and validate."""
    path = scenario_path(name_or_path)
    if not path.is_file():
        known = ", ".join(shipped_names(SCENARIOS_DIR))
        raise TaskError(f"{path}: scenario file not found (known scenarios: {known})")
    scenario = _load_file(path, ())
    validate_scenario(scenario, str(path))
    return apply_overrides(scenario, overrides, str(path)) if overrides else scenario


def _load_file(path: Path, extending: tuple[Path, ...]) -> Scenario:
    """The scenario of one file on its base's fields (recursively); `extending`: the files that
    extend this one, to refuse a cycle."""
    text = None
    try:
        text = path.read_text()
    except YAML_ERRORS as error:
        line = describe_yaml_error(error, "hardware_interface", Scenario, text)
        raise TaskError(f"{path}: {line}") from None
    scenario = _typed(path, text, None)
    if not scenario.base:
        return scenario
    base = _base_path(scenario.base, path)
    if base.resolve() in [p.resolve() for p in (*extending, path)]:
        raise TaskError(f"{path}: base: {scenario.base!r} extends this file (a cycle)")
    if not base.is_file():
        names = ", ".join(shipped_names(BASES_DIR))
        raise TaskError(
            f"{path}: base: {base} not found; accepted: a name in {BASES_DIR} ({names})"
            " or a path from this file's folder"
        )
    return replace(_typed(path, text, _load_file(base, (*extending, path))), base="")


def _typed(path: Path, text: str, defaults: Scenario | None) -> Scenario:
    try:
        return load_typed(Scenario, text, defaults=defaults)
    except YAML_ERRORS as error:
        line = describe_yaml_error(error, "hardware_interface", Scenario, text)
        raise TaskError(f"{path}: {line}") from None


def _base_path(base: str, child: Path) -> Path:
    """A base by name (station/scenarios/bases/<name>.yaml) or by path from the child's folder."""
    path = Path(base)
    if path.suffix in (".yaml", ".yml"):
        return path if path.is_absolute() else child.parent / path
    return named_or_path(base, BASES_DIR)


def apply_overrides(scenario: Scenario, overrides: str, source: str = "<scenario>") -> Scenario:
    """A copy of `scenario` with the fields of the YAML string `overrides` replaced."""
    where = f"{source} (override {overrides!r})"
    try:
        result = load_typed(Scenario, overrides, defaults=scenario)
    except YAML_ERRORS as error:
        line = describe_yaml_error(error, "hardware_interface", Scenario, overrides)
        raise TaskError(f"{where}: {line}") from None
    if result.base:
        raise TaskError(f"{where}: base: only in a scenario file (a file may extend another)")
    _check_variant_kept(scenario, result, overrides, where)
    return validate_scenario(result, where)


def _check_variant_kept(before: Scenario, after: Scenario, overrides: str, where: str) -> None:
    """Refuse an override that changed the F/T source's kind without naming the new one.

    An untagged mapping for a tagged-union field is read as its first variant: on a scenario
    with an ATI sensor, `{ft_source: {stale_after_s: 0.05}}` would silently become a default
    OptoForce (another protocol, a 100x other scale) rather than the ATI with a wider limit."""
    old, new = before.hardware_interface.ft_source, after.hardware_interface.ft_source
    if type(new) is type(old) or f"!{type(new).__name__}" in overrides:
        return
    raise _fail(
        where,
        "hardware_interface.ft_source",
        f"an untagged mapping replaces the scenario's !{type(old).__name__} ({old.kind}) by a "
        f"default !{type(new).__name__}; name the kind: ft_source: !{type(old).__name__} {{...}}",
    )


def _from_yaml(text: str) -> Scenario:
    return yaml_load_typed(schema=Scenario, data=text)


def dump_scenario(scenario: Scenario) -> str:
    """The resolved scenario as YAML (written into every run directory)."""
    return yaml_dump_typed(scenario)
