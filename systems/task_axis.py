"""Task-axis adapter: between the paper's 1-D signals and a 6-joint arm's port contract.

The task axis is the press axis of a tool tip frame T (its +z) at the task's contact pose C
(a pose of T in the world, taught with the task; x = 0 there):

- translation (the push buttons, the e-stop press): x = (p_WT - p_WC) · z_C, the travel of the tip
  along the press axis (m); v its rate (m/s); f = F_env · z_C (N);
- rotation (the selector knob, the e-stop reset): x = the turn of T about z_C (rad), v = ω_WT · z_C
  (rad/s), f = the environment's torque on the tool about the axis through the tip (N·m).

Sign (systems/admittance.py): +x is the press/twist direction and f is what the environment exerts
on the tool along +x, so pressing into a switch gives f < 0.

Measurement side (`TaskAxisMeasurement`): y = [v, x, f] from the measured joint positions and
velocities and the F/T wrench (sensor frame), using a controller-side MultibodyPlant of the arm
and the tool only -- the controller does not know the switch. Command side (`TaskAxisTarget`):
[x_c, v_c] -> the tip's target pose (C shifted along / turned about z_C by x_c, with a constant
axial press depth for the rotation tasks that need one), the other five DoF held at the task pose;
the joint position command comes from the task axis's joint path, solved before the trials and
looked up per tick (systems/axis_path.py), or from Drake's DifferentialInverseKinematicsIntegrator
working every tick. `TaskAxisAdapter` is the Diagram of the three.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.inverse_kinematics import (
    DifferentialInverseKinematicsIntegrator,
    DifferentialInverseKinematicsParameters,
)
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import Frame
from pydrake.systems.framework import (
    BasicVector,
    Context,
    Diagram,
    DiagramBuilder,
    LeafSystem,
)

from systems.axis_path import AxisPath, AxisPathLookup

TRANSLATION = "translation"
ROTATION = "rotation"
KINDS = (TRANSLATION, ROTATION)


# --------------------------------------------------------------------------------------------
# Pure math
# --------------------------------------------------------------------------------------------


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def axis_position(kind: str, X_WC: RigidTransform, X_WT: RigidTransform) -> float:
    """x of the tip pose X_WT relative to the contact pose X_WC (m or rad)."""
    if kind == TRANSLATION:
        z_C = X_WC.rotation().col(2)
        return float((X_WT.translation() - X_WC.translation()) @ z_C)
    # The turn about z_C: the angle of T's x axis in C's x-y plane (the other DoF are held, so
    # R_CT is close to a pure z rotation; atan2 keeps it well defined through ±90°).
    R_CT = (X_WC.rotation().inverse() @ X_WT.rotation()).matrix()
    return math.atan2(R_CT[1, 0], R_CT[0, 0])


def axis_velocity(kind: str, z_C: np.ndarray, V_WT: np.ndarray) -> float:
    """v from the tip's spatial velocity V_WT = [ω; v] in the world (rad/s or m/s)."""
    return float((V_WT[3:] if kind == TRANSLATION else V_WT[:3]) @ z_C)


def axis_force(
    kind: str,
    z_C: np.ndarray,
    wrench_S: np.ndarray,
    R_WS: np.ndarray,
    p_WS: np.ndarray,
    p_WT: np.ndarray,
) -> float:
    """f from the F/T wrench [F; T_S] (environment on the tool, sensor frame S, about S's origin).

    translation: the force along z_C; rotation: the moment about the axis through the tip
    (T_T = T_S + (p_WS - p_WT) × F, in the world).
    """
    force_W = R_WS @ wrench_S[:3]
    if kind == TRANSLATION:
        return float(force_W @ z_C)
    moment_W = R_WS @ wrench_S[3:] + _cross(p_WS - p_WT, force_W)
    return float(moment_W @ z_C)


def axis_target(
    kind: str, X_WC: RigidTransform, x: float, axial_offset_m: float = 0.0
) -> RigidTransform:
    """The tip's target pose at task coordinate x: C moved by x along, or turned by x about, z_C
    (plus the constant axial press depth for rotations)."""
    if kind == TRANSLATION:
        return X_WC @ RigidTransform([0.0, 0.0, x + axial_offset_m])
    return X_WC @ RigidTransform(RotationMatrix.MakeZRotation(x), [0.0, 0.0, axial_offset_m])


# --------------------------------------------------------------------------------------------
# Configuration and systems
# --------------------------------------------------------------------------------------------


@dataclass
class TaskAxisConfig:
    """The task axis and the IK limits.

    kind: "translation" or "rotation"; X_WC: the contact pose of the tip frame (world = the arm's
    base frame); axial_offset_m: constant press depth along z_C for rotations;
    velocity_lead_s: the target leads x_c by v_c times this (s), to make up for a position servo
    that smooths its command with this time constant (servoJ's lookahead): the servo then ends
    up at x_c while moving at v_c, as the admittance law expects of the robot;
    joint_velocity_limit_rad_s: |q̇| bound of the joint command (UR5: π; kept lower);
    tip_speed_limit_m_s, tip_angular_speed_limit_rad_s: Cartesian speed bounds of the tip (the
    differential IK's, and the joint path's along the axis).
    """

    kind: str
    X_WC: RigidTransform
    control_period_s: float = 0.008
    axial_offset_m: float = 0.0
    velocity_lead_s: float = 0.0
    joint_velocity_limit_rad_s: float = 1.5
    tip_speed_limit_m_s: float = 0.25
    tip_angular_speed_limit_rad_s: float = 3.0

    def validate(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"task axis kind must be one of {KINDS}, got {self.kind!r}")
        if not self.control_period_s > 0.0:
            raise ValueError(f"control_period_s must be > 0, got {self.control_period_s}")


class TaskAxisMeasurement(LeafSystem):
    """y = [v, x, f] along the task axis from the arm's measured state and the F/T wrench.

    Input ports: ur5.position_measured (nq, rad), ur5.velocity_estimated (nv, rad/s),
        ft.wrench (6: [F (N), T (N·m)], environment on the tool, sensor frame).
    Output port: measured (3): [v (m/s | rad/s), x (m | rad), f (N | N·m)].
    """

    def __init__(
        self, plant: MultibodyPlant, tip_frame: Frame, sensor_frame: Frame, config: TaskAxisConfig
    ) -> None:
        super().__init__()
        config.validate()
        self._plant = plant
        # Scratch context of the controller plant: positions and velocities are written per call.
        self._plant_context = plant.CreateDefaultContext()
        self._tip = tip_frame
        self._sensor = sensor_frame
        self._translation = config.kind == TRANSLATION
        # Per-tick constants (see `_values`): the contact frame's rows R_CW and origin as floats,
        # and the fixed pose of the sensor frame S in the tip frame T (both are frames of the
        # welded tool): R_ST and the lever c = p_WS - p_WT expressed in S, which is constant.
        self._R_CW_rows = config.X_WC.rotation().matrix().T.tolist()
        self._p_WC_list = config.X_WC.translation().tolist()
        X_TS = sensor_frame.CalcPose(self._plant_context, tip_frame)
        R_ST = X_TS.rotation().matrix().T
        self._R_ST_rows = R_ST.tolist()
        self._c_S = (R_ST @ X_TS.translation()).tolist()
        self._q = self.DeclareVectorInputPort("ur5.position_measured", plant.num_positions())
        self._v = self.DeclareVectorInputPort("ur5.velocity_estimated", plant.num_velocities())
        self._wrench = self.DeclareVectorInputPort("ft.wrench", 6)
        self.DeclareVectorOutputPort(
            "measured",
            3,
            self._calc,
            prerequisites_of_calc={self._q.ticket(), self._v.ticket(), self._wrench.ticket()},
        )

    def measure(self, q: np.ndarray, v: np.ndarray, wrench_S: np.ndarray) -> np.ndarray:
        """[v, x, f] for given joint positions, velocities and sensor wrench."""
        return np.array(self._values(q, v, wrench_S))

    def _values(self, q: np.ndarray, v: np.ndarray, wrench_S: np.ndarray) -> list[float]:
        """The quantities of axis_velocity / axis_position / axis_force on Python floats.

        This runs twice per control tick (for the admittance update and for the logger), each
        time with the caches cold from the plant's contact solve, where every distinct pybind or
        numpy call costs microseconds: so two kinematics calls, one list per quantity, and
        float arithmetic for the rest. Everything comes from the tip pose [R_WT | p_WT]: x from
        R_CT = R_CW R_WT (its first column: the turn) or the tip's offset along z_C; the force
        along, or the moment about, z_C from the axis in the sensor frame
        w = R_ST R_TW z_C: f = w · F_S, or f = w · (T_S + c_S × F_S) with c_S = p_WS - p_WT in S.
        """
        plant, ctx, tip = self._plant, self._plant_context, self._tip
        plant.SetPositions(ctx, q)
        plant.SetVelocities(ctx, v)
        (r00, r01, r02, px), (r10, r11, r12, py), (r20, r21, r22, pz) = (
            tip.CalcPoseInWorld(ctx).GetAsMatrix34().tolist()
        )
        V = tip.CalcSpatialVelocityInWorld(ctx).get_coeffs().tolist()  # [ω; v]
        (xx, xy, xz), (yx, yy, yz), (zx, zy, zz) = self._R_CW_rows
        ux = zx * r00 + zy * r10 + zz * r20  # z_C in T: R_TW z_C
        uy = zx * r01 + zy * r11 + zz * r21
        uz = zx * r02 + zy * r12 + zz * r22
        (a0, a1, a2), (b0, b1, b2), (c0, c1, c2) = self._R_ST_rows
        wx = a0 * ux + a1 * uy + a2 * uz
        wy = b0 * ux + b1 * uy + b2 * uz
        wz = c0 * ux + c1 * uy + c2 * uz
        Fx, Fy, Fz, Tx, Ty, Tz = wrench_S.tolist()
        if self._translation:
            cx, cy, cz = self._p_WC_list
            x = (px - cx) * zx + (py - cy) * zy + (pz - cz) * zz
            rate = V[3] * zx + V[4] * zy + V[5] * zz
            return [rate, x, wx * Fx + wy * Fy + wz * Fz]
        # The turn about z_C: the angle of T's x axis in C's x-y plane (the other DoF are held, so
        # R_CT is close to a pure z rotation; atan2 keeps it well defined through ±90°).
        x = math.atan2(yx * r00 + yy * r10 + yz * r20, xx * r00 + xy * r10 + xz * r20)
        rate = V[0] * zx + V[1] * zy + V[2] * zz
        dx, dy, dz = self._c_S
        mx = Tx + (dy * Fz - dz * Fy)
        my = Ty + (dz * Fx - dx * Fz)
        mz = Tz + (dx * Fy - dy * Fx)
        return [rate, x, wx * mx + wy * my + wz * mz]

    def _calc(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(
            self._values(self._q.Eval(context), self._v.Eval(context), self._wrench.Eval(context))
        )


class TaskAxisTarget(LeafSystem):
    """[x_c, v_c] -> the tip's target pose (abstract RigidTransform, world frame).

    Input port: command (2): [x_c (m | rad), v_c (m/s | rad/s)]; the target is at
    x_c + v_c · velocity_lead_s.
    Output port: X_WT_desired (RigidTransform).
    """

    def __init__(self, config: TaskAxisConfig) -> None:
        super().__init__()
        config.validate()
        self._translation = config.kind == TRANSLATION
        self._lead_s = float(config.velocity_lead_s)
        self._axial = float(config.axial_offset_m)
        self._R_WC = config.X_WC.rotation()
        self._p_WC_list = config.X_WC.translation().tolist()
        self._z_C_list = config.X_WC.rotation().col(2).tolist()
        # A turn about z_C leaves axis_target's translation X_WC · (0, 0, d) unchanged.
        self._p_turn = (config.X_WC @ RigidTransform([0.0, 0.0, self._axial])).translation()
        self._command = self.DeclareVectorInputPort("command", 2)
        self.DeclareAbstractOutputPort(
            "X_WT_desired",
            lambda: AbstractValue.Make(RigidTransform(config.X_WC)),
            self._calc,
            prerequisites_of_calc={self._command.ticket()},
        )

    def _calc(self, context: Context, output: AbstractValue) -> None:
        # axis_target, written into the output's RigidTransform in place (every control tick,
        # where each new pybind object costs): a shift along z_C, p_WC + z_C d, or a turn,
        # R_WC R_z(x), at the fixed translation.
        x_c, v_c = self._command.Eval(context).tolist()
        x = x_c + v_c * self._lead_s
        if self._translation:
            d = x + self._axial
            (px, py, pz), (zx, zy, zz) = self._p_WC_list, self._z_C_list
            output.get_mutable_value().set(self._R_WC, [px + zx * d, py + zy * d, pz + zz * d])
            return
        R_WT = self._R_WC @ RotationMatrix.MakeZRotation(x)
        output.get_mutable_value().set(R_WT, self._p_turn)


def make_diff_ik_parameters(plant: MultibodyPlant, config: TaskAxisConfig) -> object:
    """Differential IK limits: joint positions from the plant, joint and tip speeds bounded."""
    nq, nv = plant.num_positions(), plant.num_velocities()
    params = DifferentialInverseKinematicsParameters(nq, nv)
    params.set_time_step(config.control_period_s)
    params.set_joint_position_limits(
        (plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits())
    )
    v_max = np.full(nv, config.joint_velocity_limit_rad_s)
    params.set_joint_velocity_limits((-v_max, v_max))
    params.set_end_effector_translational_velocity_limits(
        np.full(3, -config.tip_speed_limit_m_s), np.full(3, config.tip_speed_limit_m_s)
    )
    params.set_end_effector_angular_speed_limit(config.tip_angular_speed_limit_rad_s)
    return params


class TaskAxisAdapter(Diagram):
    """TaskAxisMeasurement + TaskAxisTarget + the joint command: an AxisPathLookup on `path`
    (`clamp_to_path`: AxisPathLookup's clamp), or without one Drake's
    DifferentialInverseKinematicsIntegrator.

    Input ports: ur5.position_measured (nq), ur5.velocity_estimated (nv), ft.wrench (6),
        command (2): [x_c, v_c] from the admittance controller.
    Output ports: measured (3): y = [v, x, f]; ur5.position (nq): the joint position command;
        X_WT_desired: the tip's target pose.
    `reset(root_context, q)` puts the joint command's state at q (call it per episode).
    """

    def __init__(
        self,
        plant: MultibodyPlant,
        tip_frame: Frame,
        sensor_frame: Frame,
        config: TaskAxisConfig,
        path: AxisPath | None = None,
        clamp_to_path: bool = False,
    ) -> None:
        super().__init__()
        config.validate()
        self._plant = plant  # the IK integrator and the measurement keep references to it
        builder = DiagramBuilder()
        measurement = builder.AddNamedSystem(
            "task_axis_measurement", TaskAxisMeasurement(plant, tip_frame, sensor_frame, config)
        )
        target = builder.AddNamedSystem("task_axis_target", TaskAxisTarget(config))
        if path is None:
            joints = builder.AddNamedSystem(
                "diff_ik",
                DifferentialInverseKinematicsIntegrator(
                    plant,
                    plant.world_frame(),
                    tip_frame,
                    config.control_period_s,
                    make_diff_ik_parameters(plant, config),
                ),
            )
            builder.Connect(
                target.GetOutputPort("X_WT_desired"), joints.GetInputPort("X_AE_desired")
            )
            builder.ExportInput(target.GetInputPort("command"), "command")
        else:
            joints = builder.AddNamedSystem(
                "joint_path",
                AxisPathLookup(
                    path,
                    config.control_period_s,
                    config.velocity_lead_s,
                    clamp_to_path,
                    config.joint_velocity_limit_rad_s,
                    config.tip_speed_limit_m_s
                    if config.kind == TRANSLATION
                    else config.tip_angular_speed_limit_rad_s,
                ),
            )
            command = builder.ExportInput(joints.GetInputPort("command"), "command")
            builder.ConnectInput(command, target.GetInputPort("command"))
        for name in ("ur5.position_measured", "ur5.velocity_estimated", "ft.wrench"):
            builder.ExportInput(measurement.GetInputPort(name), name)
        builder.ExportOutput(measurement.GetOutputPort("measured"), "measured")
        builder.ExportOutput(joints.GetOutputPort("joint_positions"), "ur5.position")
        builder.ExportOutput(target.GetOutputPort("X_WT_desired"), "X_WT_desired")
        builder.BuildInto(self)
        self._measurement = measurement
        self._joints = joints

    @property
    def measurement(self) -> TaskAxisMeasurement:
        return self._measurement

    def reset(self, root_context: Context, q: np.ndarray) -> None:
        """Start the joint command at the joint positions q (the episode's start pose)."""
        context = self._joints.GetMyMutableContextFromRoot(root_context)
        if isinstance(self._joints, AxisPathLookup):
            self._joints.set_positions(context, q)
        else:
            self._joints.SetPositions(context, q)
