"""The models and the task geometry every rig shares: the UR5, the multi-tool and the switch
box (models/, one package), the controller's plant (arm and tool only), and where each task puts
the tool: its contact pose, its axis and its start pose.

The simulated station (station/sim_station.py) adds the box, the contact and the servo to these;
the hardware rig and the emulator use them as they are, so that the robot's controller knows the
same scene the simulation runs.

The switch box lies on the table in front of the arm's zero pose with its panel facing up, so
every press is downwards and every twist is about a vertical axis; `task_frames` gives each
task's contact pose of the tool tip and `start_positions` the arm's joint angles for the task's
start pose.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.geometry import SceneGraph
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex
from pydrake.solvers import Solve

from station.scenario import Scenario
from station.ur5_meshes import draw_with_meshes
from systems.switch_laws import SwitchBoxConfig
from systems.task_axis import ROTATION, TRANSLATION, axis_target

PACKAGE_XML = Path(__file__).resolve().parent.parent / "models" / "package.xml"
UR5_URL = "package://ilc_admittance_models/ur5/ur5.sdf"
TOOL_URL = "package://ilc_admittance_models/tool/multi_tool.sdf"
SWITCH_BOX_URL = "package://ilc_admittance_models/switch_box/switch_box.sdf"
UR5_JOINTS = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")

TASK_KIND = {
    "press_auto_reset": TRANSLATION,
    "press_estop": TRANSLATION,
    "twist_gear_knob": ROTATION,
    "reset_estop": ROTATION,
}
TIP_FRAMES = {"push": "push_tip", "knob": "knob_tip", "cap": "cap_tip"}
#: Turn of each tip frame about its press axis at the contact pose (deg): chosen for comfortable
#: joint angles with the box in its default place (the knob's fork must also lie along the bar).
TIP_YAW_DEG = {"push": 0.0, "knob": 180.0, "cap": 90.0}
#: The moving body a tool touches on each device; its body frame's origin is the centre of its
#: outer face (switch_box.sdf), which is where the task's contact pose sits.
DEVICE_BODY = {
    "button_1": "button_1",
    "button_2": "button_2",
    "knob": "knob",
    "estop": "estop_head",
}
KNOB_SLOT_DEPTH_M = 0.014  # the fork's slot floor is this far behind knob_tip (multi_tool.sdf)
#: A nominal "elbow up, tool down" pose: the seed and the cost centre of the start-pose IK.
NOMINAL_Q = np.array([0.0, -1.2, 1.8, -2.2, -1.57, 0.0])


def add_package(parser: Parser) -> Parser:
    parser.package_map().AddPackageXml(str(PACKAGE_XML))
    return parser


def add_arm_and_tool(
    plant: MultibodyPlant, scene_graph: SceneGraph | None = None
) -> tuple[ModelInstanceIndex, ModelInstanceIndex]:
    """UR5 welded at the world origin and the multi-tool welded on its flange (identity). With
    the plant's `scene_graph` (a scene that is drawn) the arm is drawn with the UR5's meshes
    where the `visual` extra is installed (station/ur5_meshes.py)."""
    parser = add_package(Parser(plant))
    (ur5,) = parser.AddModels(url=UR5_URL)
    if scene_graph is not None:
        draw_with_meshes(plant, scene_graph, ur5, str(PACKAGE_XML), UR5_URL)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base", ur5))
    (tool,) = parser.AddModels(url=TOOL_URL)
    plant.WeldFrames(plant.GetFrameByName("tool0", ur5), plant.GetFrameByName("ft_sensor", tool))
    return ur5, tool


@functools.cache
def device_face_in_box(device: str) -> tuple[float, float, float]:
    """Centre of the device's outer face at rest in the switch_box frame, read from the model."""
    plant = MultibodyPlant(0.0)
    (box,) = add_package(Parser(plant)).AddModels(url=SWITCH_BOX_URL)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("switch_box", box))
    plant.Finalize()
    context = plant.CreateDefaultContext()
    X = plant.GetBodyByName(DEVICE_BODY[device], box).body_frame().CalcPoseInWorld(context)
    return tuple(float(v) for v in X.translation())


def switch_box_pose(scenario: Scenario) -> RigidTransform:
    """X_W_box from the scenario (world = UR5 base frame)."""
    rpy = RollPitchYaw(np.radians(scenario.switch_box.rpy_deg))
    return RigidTransform(rpy, np.array(scenario.switch_box.xyz_m, dtype=float))


def make_controller_plant() -> tuple[MultibodyPlant, ModelInstanceIndex, ModelInstanceIndex]:
    """The controller's model: UR5 + tool only (the controller must not know the switch box)."""
    plant = MultibodyPlant(0.0)
    ur5, tool = add_arm_and_tool(plant)
    plant.Finalize()
    return plant, ur5, tool


@dataclass
class TaskFrames:
    """Where a task happens, in the world (UR5 base) frame.

    kind: "translation" (x along the tip's +z) or "rotation" (x about it).
    tip_frame: name of the tool's tip frame (in the multi_tool instance).
    X_WC: the contact pose of the tip frame: x = 0 there.
    x_start: the task-axis coordinate of the start pose (m or rad).
    axial_offset_m: for rotations, a constant press depth along +z (the e-stop reset).
    """

    kind: str
    tip_frame: str
    X_WC: RigidTransform
    x_start: float
    axial_offset_m: float


def task_frames(scenario: Scenario) -> TaskFrames:
    """The contact pose and start coordinate of the scenario's task."""
    device = scenario.resolved_device
    end = scenario.resolved_tool_end
    face = np.array(device_face_in_box(device), dtype=float)
    geometry = scenario.geometry
    axial = 0.0
    if scenario.task == "twist_gear_knob":
        # Seat the fork's slot floor just above the bar's top: the tip goes into the panel
        # (-x of the box) by the slot depth, minus the clearance.
        face[0] += geometry.knob_engage_clearance_m - KNOB_SLOT_DEPTH_M
    if scenario.task == "reset_estop":
        # The latched head rests at the latched depth; the cap presses on into it meanwhile.
        face[0] -= SwitchBoxConfig(preset=scenario.switch_preset).resolved_estop().latched_depth_m
        axial = geometry.estop_reset_press_depth_m
    # Tip +z along -x of the box (into the panel); its x along the box's z turned by the yaw.
    R_box_tip = RotationMatrix.MakeYRotation(-math.pi / 2) @ RotationMatrix.MakeZRotation(
        math.radians(TIP_YAW_DEG[end])
    )
    X_WC = switch_box_pose(scenario) @ RigidTransform(R_box_tip, face)
    kind = TASK_KIND[scenario.task]
    x_start = -geometry.start_gap_m if kind == TRANSLATION else 0.0
    return TaskFrames(kind, TIP_FRAMES[end], X_WC, x_start, axial)


def tip_target(frames: TaskFrames, x: float, axial_m: float | None = None) -> RigidTransform:
    """Pose of the tip frame at task coordinate x (the contact pose shifted/turned by x)."""
    axial = frames.axial_offset_m if axial_m is None else axial_m
    return axis_target(frames.kind, frames.X_WC, x, axial)


def solve_positions(
    plant: MultibodyPlant,
    tool: ModelInstanceIndex,
    tip_frame: str,
    X_W_tip: RigidTransform,
    seed: np.ndarray = NOMINAL_Q,
) -> np.ndarray:
    """Joint angles putting the tip frame at X_W_tip (position 1e-8 m, orientation 1e-6 rad),
    closest to the seed; raises RuntimeError if unreachable."""
    ik = InverseKinematics(plant)
    frame = plant.GetFrameByName(tip_frame, tool)
    p = X_W_tip.translation()
    ik.AddPositionConstraint(frame, np.zeros(3), plant.world_frame(), p - 1e-8, p + 1e-8)
    ik.AddOrientationConstraint(
        frame, RotationMatrix(), plant.world_frame(), X_W_tip.rotation(), 1e-6
    )
    q = ik.q()
    prog = ik.get_mutable_prog()
    prog.AddQuadraticErrorCost(np.eye(len(seed)), seed, q)
    prog.SetInitialGuess(q, seed)
    result = Solve(prog)
    if not result.is_success():
        raise RuntimeError(f"no joint solution for {tip_frame} at {p} (IK failed)")
    return result.GetSolution(q)


def start_positions(scenario: Scenario) -> np.ndarray:
    """The arm's joint angles at the task's start pose (solved once, on the controller plant)."""
    plant, _, tool = make_controller_plant()
    frames = task_frames(scenario)
    start_axial = 0.0  # the e-stop reset starts touching the head and presses in from there
    return solve_positions(
        plant, tool, frames.tip_frame, tip_target(frames, frames.x_start, start_axial)
    )
