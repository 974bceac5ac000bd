"""The simulated hardware station: UR5 + multi-tool + F/T sensor + switch box in a MultibodyPlant.

`build_sim_station(scenario, meshcat)` builds a Diagram (station/make_station.py's `MakeStation`
without `hardware`) that exports the port contract of ARCHITECTURE.md with the names the
hardware interface uses:

    input   ur5.position (6)            servoJ-like joint position command (rad)
    outputs ur5.position_measured (6)   rad
            ur5.velocity_estimated (6)  rad/s
            ur5.state_estimated (12)    [q; v]
            ft.wrench (6)               [F (N), T (N·m)] of the environment on the tool, in the
                                        sensor frame `ft_frame`, tool weight compensated
            station.status (8)          fault flags, the hardware's layout (safety_supervisor
                                        STATUS_SIZE / FAULT_NAMES: F/T stale, link lost,
                                        protective stop, ...): always 0 in simulation
    sim-only extras (no controller may use them): switch_state (5), switch_positions (5),
            ft.wrench_ideal (6), contact_results, query_object, body_poses.

The UR5 is position servoed like servoJ: the command is smoothed by a first-order filter (the
role of servoJ's lookahead time; without it the paper's admittance law, which re-bases every
command on the measured position, turns the servo's delay into a growing 40 Hz oscillation),
and the plant's PD-controlled joint actuators (SAP) track the smoothed command, with the arm's
and tool's gravity torques fed forward within the effort limits (`GravityCompensation`).

Speed: the plant steps at 4 ms (the switch springs are explicit forces, stable at that step
for both presets; 8 ms is not), and the hydroelastic meshes of the button caps, the knob and the
tool ends are coarsened (`coarsen_hydroelastic_meshes`), which cuts the contact polygons of a
press, and with them SAP's constraints (docs/benchmarks.md). The models and where each task puts
the tool are station/geometry.py's, shared with the hardware rig.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np
from pydrake.geometry import (
    Meshcat,
    ProximityProperties,
    RoleAssign,
    SceneGraph,
)
from pydrake.lcm import DrakeLcm
from pydrake.multibody.meshcat import ContactVisualizer, ContactVisualizerParams
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex, PdControllerGains
from pydrake.systems.controllers import InverseDynamics
from pydrake.systems.framework import (
    Context,
    Diagram,
    DiagramBuilder,
)
from pydrake.systems.primitives import (
    ConstantVectorSource,
    Demultiplexer,
    LinearSystem,
    Saturation,
    ZeroOrderHold,
)
from pydrake.visualization import ApplyVisualizationConfig, VisualizationConfig

from station.geometry import (
    SWITCH_BOX_URL,
    UR5_JOINTS,
    TaskFrames,
    add_arm_and_tool,
    add_package,
    make_controller_plant,
    start_positions,
    switch_box_pose,
    task_frames,
)
from station.scenario import Scenario, validate_scenario
from systems.ft_sensor import FtSensorModel
from systems.safety_supervisor import FAULT_NAMES, STATUS_SIZE
from systems.switch_laws import SwitchBoxConfig
from systems.switches import SwitchBoxMechanics, add_switch_box_mechanics, apply_switch_damping

#: The random stream of the start pose's scatter (SimStation.start_pose), apart from the noise's.
START_POSE_STREAM = 1
#: station.status: the hardware interface's flags, so both branches export the same port.
STATUS_FLAGS = FAULT_NAMES[:STATUS_SIZE]


def coarsen_hydroelastic_meshes(
    plant: MultibodyPlant,
    scene_graph: SceneGraph,
    instance: ModelInstanceIndex,
    hint_m: float,
    keep: tuple[str, ...] = (),
) -> None:
    """Set the hydroelastic mesh resolution hint of every collision geometry of `instance` that
    has one to `hint_m` (m) -- but never finer than the model file's (0 keeps them all).

    Hydroelastic contact dominates the run time and grows with the number of contact polygons
    (SAP gets one constraint per polygon). The faces the tool touches are flat, so a coarser prism
    around a cap, or a coarser tet mesh in a tool tip, changes the contact little; masses,
    inertias and joints are untouched. Bodies or geometries whose name starts with one of
    `keep` keep their hints.
    """
    if hint_m <= 0.0:
        return
    inspector = scene_graph.model_inspector()
    for body_index in plant.GetBodyIndices(instance):
        body = plant.get_body(body_index)
        if body.name().startswith(keep) and keep:
            continue
        for geometry_id in plant.GetCollisionGeometriesForBody(body):
            name = inspector.GetName(geometry_id).split("::")[-1]
            if name.startswith(keep) and keep:
                continue
            props = ProximityProperties(inspector.GetProximityProperties(geometry_id))
            if not props.HasProperty("hydroelastic", "resolution_hint"):
                continue
            current = props.GetProperty("hydroelastic", "resolution_hint")
            if hint_m > current:
                props.UpdateProperty("hydroelastic", "resolution_hint", hint_m)
                scene_graph.AssignRole(
                    plant.get_source_id(), geometry_id, props, RoleAssign.kReplace
                )


def servo_smoothing_filter(n: int, time_constant_s: float, time_step_s: float) -> LinearSystem:
    """Discrete first-order smoothing of a joint position command, as servoJ's lookahead does.

    State q_d (rad): q_d[k+1] = a q_d[k] + (1 - a) q_c[k], a = exp(-Δt / τ); output the PD
    actuators' desired state [q_d; (q_c - q_d) / τ] (rad, rad/s). A C++ LinearSystem, so the
    per-step cost stays out of Python.
    """
    a = math.exp(-time_step_s / time_constant_s)
    eye = np.eye(n)
    return LinearSystem(
        A=a * eye,
        B=(1.0 - a) * eye,
        C=np.vstack([eye, -eye / time_constant_s]),
        D=np.vstack([np.zeros((n, n)), eye / time_constant_s]),
        time_period=time_step_s,
    )


class GravityCompensation(Diagram):
    """Feed-forward gravity torques of the arm + tool, clipped to the joint effort limits.

    Input port `ur5.state` (12): measured [q (rad); v (rad/s)]. Output port `actuation` (6,
    N·m): -τ_g(q) of the controller plant (UR5 + tool), clipped to ±effort limit, so that the
    PD servo only has to supply the tracking torques, as in the UR's own joint controllers.
    The torques are refreshed every `update_period_s` and held in between (the arm moves well
    under 1 rad/s, so they change by far less than a percent within a control period).

    Built from C++ systems (InverseDynamics in gravity-compensation mode -> Saturation ->
    ZeroOrderHold), so the per-tick cost stays out of Python; `torques` computes the same
    values for one configuration.
    """

    def __init__(
        self, plant: MultibodyPlant, effort_limits: np.ndarray, update_period_s: float
    ) -> None:
        super().__init__()
        self._plant = plant  # InverseDynamics keeps a reference to it
        # Scratch context of the controller plant for `torques`.
        self._plant_context = plant.CreateDefaultContext()
        self._limits = np.asarray(effort_limits, dtype=float)
        nq = plant.num_positions()
        builder = DiagramBuilder()
        gravity = builder.AddNamedSystem(
            "gravity_torques",
            InverseDynamics(plant, InverseDynamics.InverseDynamicsMode.kGravityCompensation),
        )
        clip = builder.AddNamedSystem("effort_limits", Saturation(-self._limits, self._limits))
        self._hold = builder.AddNamedSystem("hold", ZeroOrderHold(update_period_s, nq))
        builder.Connect(gravity.get_output_port(), clip.get_input_port())
        builder.Connect(clip.get_output_port(), self._hold.get_input_port())
        builder.ExportInput(gravity.get_input_port_estimated_state(), "ur5.state")
        builder.ExportOutput(self._hold.get_output_port(), "actuation")
        builder.BuildInto(self)

    def torques(self, q: np.ndarray) -> np.ndarray:
        """-τ_g(q), clipped to the effort limits (N·m)."""
        self._plant.SetPositions(self._plant_context, q)
        tau_g = self._plant.CalcGravityGeneralizedForces(self._plant_context)
        return np.clip(-tau_g, -self._limits, self._limits)

    def reset(self, context: Context, q: np.ndarray) -> None:
        """Hold the torques of configuration q until the first update."""
        hold_context = self.GetMutableSubsystemContext(self._hold, context)
        hold_context.SetDiscreteState(self.torques(q))


@dataclass
class SimStation:
    """A built station Diagram and the handles its users need (rig, tests, apps)."""

    diagram: Diagram
    plant: MultibodyPlant
    scene_graph: SceneGraph
    ur5: ModelInstanceIndex
    tool: ModelInstanceIndex
    switch_box: ModelInstanceIndex
    mechanics: SwitchBoxMechanics
    sensor: FtSensorModel
    servo_filter: LinearSystem
    gravity: GravityCompensation | None
    scenario: Scenario
    frames: TaskFrames
    q_start: np.ndarray

    def reset(self, root: Context, iteration: int = 0) -> None:
        """The task's start state: arm at rest at q_start (off it by this iteration's draw of
        the scenario's start_pose_scatter_rad), switches at rest, the e-stop latched for
        reset_estop, the command path primed there, this iteration's sensor noise."""
        q = self.start_pose(iteration)
        plant_context = self.plant.GetMyMutableContextFromRoot(root)
        self.plant.SetPositions(plant_context, self.ur5, q)
        self.plant.SetVelocities(plant_context, self.ur5, np.zeros(6))
        self.reset_switch_box(root)
        self.servo_filter.GetMyMutableContextFromRoot(root).SetDiscreteState(q)
        if self.gravity is not None:
            self.gravity.reset(self.gravity.GetMyMutableContextFromRoot(root), q)
        sensor_context = self.sensor.GetMyMutableContextFromRoot(root)
        self.sensor.reset(sensor_context)
        self.sensor.draw_noise(sensor_context, iteration)

    def start_pose(self, iteration: int) -> np.ndarray:
        """Where trial `iteration` starts: q_start, scattered by the scenario's
        start_pose_scatter_rad (a stream of its own beside the sensor noise's)."""
        sigma = self.scenario.start_pose_scatter_rad
        if sigma == 0.0:
            return self.q_start
        seed = [int(self.scenario.ft_sensor.noise_seed), int(iteration), START_POSE_STREAM]
        return self.q_start + np.random.default_rng(seed).normal(0.0, sigma, len(self.q_start))

    def reset_switch_box(self, root: Context, task: str = "") -> None:
        """Every switch at rest in the start state of `task` (default: the scenario's): the
        e-stop released, or latched for reset_estop."""
        plant_context = self.plant.GetMyMutableContextFromRoot(root)
        self.plant.SetPositions(plant_context, self.switch_box, np.zeros(5))
        self.plant.SetVelocities(plant_context, self.switch_box, np.zeros(5))
        latched = (task or self.scenario.task) == "reset_estop"
        mech_context = self.mechanics.GetMyMutableContextFromRoot(root)
        self.mechanics.set_estop_latched(mech_context, latched, self.plant, plant_context)


def station_switch_config(scenario: Scenario) -> SwitchBoxConfig:
    """The switch mechanics' configuration of the station.

    The latch state machine runs at the control period: a faster one only adds Python calls
    (the latch reacts within 8 ms, well inside a press's 0.1 s at the bottom of its stroke).
    """
    return SwitchBoxConfig(
        preset=scenario.switch_preset, latch_update_period_s=scenario.control_period_s
    )


#: Drake's LCM URL that publishes nothing: the station shows itself in Meshcat only.
NO_LCM = "memq://null"
#: The contact arrows' scale: a press's 10 N as 5 cm (Drake's default draws it 1 m long).
CONTACT_NEWTONS_PER_METER = 200.0


def add_visualization(
    builder: DiagramBuilder,
    plant: MultibodyPlant,
    scene_graph: SceneGraph,
    meshcat: Meshcat,
    config: VisualizationConfig,
) -> None:
    """Drake's `ApplyVisualizationConfig` into `meshcat` (never over LCM), with the contact
    forces (its publish_contacts) drawn at the station's scale."""
    shown = copy.copy(config)
    shown.publish_contacts = False
    ApplyVisualizationConfig(
        shown,
        builder,
        plant=plant,
        scene_graph=scene_graph,
        meshcat=meshcat,
        lcm=DrakeLcm(NO_LCM),
    )
    if config.publish_contacts:
        ContactVisualizer.AddToBuilder(
            builder,
            plant,
            meshcat,
            ContactVisualizerParams(
                publish_period=config.publish_period,
                newtons_per_meter=CONTACT_NEWTONS_PER_METER,
                delete_on_initialization_event=config.delete_on_initialization_event,
            ),
        )


#: What `add_station_plant` returns: plant, scene graph, ur5, tool, switch box, effort limits.
StationPlant = tuple[
    MultibodyPlant, SceneGraph, ModelInstanceIndex, ModelInstanceIndex, ModelInstanceIndex,
    np.ndarray,
]  # fmt: skip


def add_station_plant(builder: DiagramBuilder, scenario: Scenario) -> StationPlant:
    """The station's finalized plant and scene graph in `builder`: arm, tool and switch box with
    the scenario's contact settings, mesh coarsening and PD servo gains.

    Returns (plant, scene_graph, ur5, tool, switch_box, effort limits of the UR5 joints); shared
    by the station and by the plant-alone benchmark, so that both simulate the same scene.
    """
    plant, scene_graph = AddMultibodyPlant(scenario.plant_config, builder)
    ur5, tool = add_arm_and_tool(plant, scene_graph)
    (box,) = add_package(Parser(plant)).AddModels(url=SWITCH_BOX_URL)
    plant.WeldFrames(
        plant.world_frame(), plant.GetFrameByName("switch_box", box), switch_box_pose(scenario)
    )
    # The e-stop head keeps its fine mesh: the cap's pads ride at 17 mm on its 20 mm rim, and a
    # coarse prism's flats would come within the pads' reach.
    coarsen_hydroelastic_meshes(
        plant, scene_graph, box, scenario.switch_mesh_resolution_hint_m, keep=("estop_head",)
    )
    # The cap's pads get their own hint: 2 mm spheres meshed at 6 mm let a 44 N push punch
    # through the e-stop head (the datasheet preset).
    coarsen_hydroelastic_meshes(
        plant, scene_graph, tool, scenario.tool_mesh_resolution_hint_m, keep=("cap_end_pad",)
    )
    coarsen_hydroelastic_meshes(
        plant, scene_graph, tool, scenario.cap_pad_mesh_resolution_hint_m, keep=("push", "knob")
    )
    effort = np.zeros(6)
    for i, name in enumerate(UR5_JOINTS):
        actuator = plant.GetJointActuatorByName(name, ur5)
        actuator.set_controller_gains(
            PdControllerGains(p=scenario.servo.kp[i], d=scenario.servo.kd[i])
        )
        effort[i] = actuator.effort_limit()
    apply_switch_damping(plant, box, station_switch_config(scenario))
    plant.Finalize()
    return plant, scene_graph, ur5, tool, box, effort


def build_sim_station(scenario: Scenario, meshcat: Meshcat | None = None) -> SimStation:
    """Build the station Diagram (named "station") with handles; see the module docstring."""
    validate_scenario(scenario)
    builder = DiagramBuilder()
    plant, scene_graph, ur5, tool, box, effort = add_station_plant(builder, scenario)

    mechanics = add_switch_box_mechanics(builder, plant, box, station_switch_config(scenario))

    # servoJ: the joint position command -> desired [q; v] of the PD actuators, through the
    # servo's first-order smoothing (what servoJ's lookahead time does on the UR).
    servo_filter = builder.AddNamedSystem(
        "servo_smoothing",
        servo_smoothing_filter(
            6, scenario.servo.lookahead_time_constant_s, scenario.plant_config.time_step
        ),
    )
    builder.Connect(servo_filter.get_output_port(), plant.get_desired_state_input_port(ur5))
    builder.ExportInput(servo_filter.get_input_port(), "ur5.position")

    controller_plant, _, _ = make_controller_plant()
    state_port = plant.get_state_output_port(ur5)
    gravity = None
    if scenario.servo.gravity_compensation:
        gravity = builder.AddNamedSystem(
            "gravity_compensation",
            GravityCompensation(controller_plant, effort, scenario.control_period_s),
        )
        builder.Connect(state_port, gravity.get_input_port())
        builder.Connect(gravity.get_output_port(), plant.get_actuation_input_port(ur5))
    else:
        zero = builder.AddNamedSystem("zero_actuation", ConstantVectorSource(np.zeros(6)))
        builder.Connect(zero.get_output_port(), plant.get_actuation_input_port(ur5))

    demux = builder.AddNamedSystem("ur5_state_demux", Demultiplexer([6, 6]))
    builder.Connect(state_port, demux.get_input_port())
    builder.ExportOutput(demux.get_output_port(0), "ur5.position_measured")
    builder.ExportOutput(demux.get_output_port(1), "ur5.velocity_estimated")
    builder.ExportOutput(state_port, "ur5.state_estimated")

    weld = plant.GetJointByName("ft_weld", tool)
    sensor = builder.AddNamedSystem("ft_sensor", FtSensorModel(plant, weld, scenario.ft_sensor))
    builder.Connect(plant.get_reaction_forces_output_port(), sensor.GetInputPort("reaction_forces"))
    builder.Connect(plant.get_state_output_port(), sensor.GetInputPort("plant_state"))
    builder.ExportOutput(sensor.GetOutputPort("wrench"), "ft.wrench")
    builder.ExportOutput(sensor.GetOutputPort("wrench_ideal"), "ft.wrench_ideal")

    status = builder.AddNamedSystem(
        "station_status", ConstantVectorSource(np.zeros(len(STATUS_FLAGS)))
    )
    builder.ExportOutput(status.get_output_port(), "station.status")
    builder.ExportOutput(mechanics.GetOutputPort("switch_state"), "switch_state")
    builder.ExportOutput(mechanics.GetOutputPort("switch_positions"), "switch_positions")
    builder.ExportOutput(plant.get_contact_results_output_port(), "contact_results")
    builder.ExportOutput(plant.get_body_poses_output_port(), "body_poses")
    builder.ExportOutput(scene_graph.get_query_output_port(), "query_object")

    if meshcat is not None:
        add_visualization(builder, plant, scene_graph, meshcat, scenario.visualization)

    diagram = builder.Build()
    diagram.set_name("station")
    frames = task_frames(scenario)
    q_start = start_positions(scenario)
    plant.SetDefaultPositions(ur5, q_start)
    return SimStation(
        diagram=diagram,
        plant=plant,
        scene_graph=scene_graph,
        ur5=ur5,
        tool=tool,
        switch_box=box,
        mechanics=mechanics,
        sensor=sensor,
        servo_filter=servo_filter,
        gravity=gravity,
        scenario=scenario,
        frames=frames,
        q_start=q_start,
    )
