"""The task axis's joint path: inverse kinematics solved before the trials, looked up per tick.

The admittance commands one coordinate x along a fixed task axis (systems/task_axis.py), so every
pose a trial can reach lies on a one-dimensional path q(x). `solve_axis_path` solves it on a fine
uniform grid of x before the first trial: Newton's method on the controller plant's kinematics
(the arm is not redundant: six joints, six pose constraints), from the episode's start pose
outward, each point seeded by its neighbour, so the path is the continuous branch through the
start pose; the slope dq/dx at each point comes from the same Jacobian. In the control tick
`AxisPath.positions` evaluates the cubic Hermite spline of those points: a few microseconds, the
same every tick, and no solver that can fail in the real-time loop.

Outside the solved range the path is not extrapolated. On the robot the joint command is then NaN,
which the safety supervisor refuses as a non-finite command (it trips and holds the arm). The
simulated station has no supervisor, and its plant cannot take a NaN: there the command stops at
the path's end (`AxisPathLookup(clamp=True)`), a margin past the stroke, deep in the
switch, so such a trial's error shows what it commanded.

The lookup moves along the path no faster than the joint and tip speed bounds it is given (those
of the differential IK it replaces, TaskAxisConfig): a command that asks for more (a switch that
gives way under a soft admittance) is followed at the bound and caught up with, as the
differential IK would, rather than passed on for the safety supervisor to trip on.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import Frame, JacobianWrtVariable
from pydrake.systems.framework import Context, LeafSystem

#: Newton's stopping tolerance on the pose error (m and rad), and its iteration budget.
NEWTON_TOLERANCE = 1e-12
NEWTON_ITERATIONS = 30


@dataclass(frozen=True)
class AxisPath:
    """Joint positions q (n, nq) and slopes dq/dx (n, nq) on n evenly spaced x over
    [x_min, x_max]."""

    x_min: float
    x_max: float
    q: np.ndarray
    slope: np.ndarray

    @property
    def step(self) -> float:
        return (self.x_max - self.x_min) / (len(self.q) - 1)

    def positions(self, x: float) -> np.ndarray:
        """q(x) on the cubic Hermite spline of the grid; NaN outside [x_min, x_max]."""
        if not self.x_min <= x <= self.x_max:  # also False for a NaN x
            return np.full(self.q.shape[1], math.nan)
        step = self.step
        u = (x - self.x_min) / step
        i = min(int(u), len(self.q) - 2)
        t = u - i
        t2, t3 = t * t, t * t * t
        h00, h10 = 2.0 * t3 - 3.0 * t2 + 1.0, (t3 - 2.0 * t2 + t) * step
        h01, h11 = 3.0 * t2 - 2.0 * t3, (t3 - t2) * step
        q, s = self.q, self.slope
        return h00 * q[i] + h10 * s[i] + h01 * q[i + 1] + h11 * s[i + 1]


def pose_error(X_target: RigidTransform, X_now: RigidTransform) -> np.ndarray:
    """[rotation (axis-angle), translation] taking X_now to X_target, in the world frame."""
    rotation = (X_target.rotation() @ X_now.rotation().inverse()).ToAngleAxis()
    angle = rotation.angle() * rotation.axis()
    return np.concatenate([angle, X_target.translation() - X_now.translation()])


def solve_axis_path(
    plant: MultibodyPlant,
    tip_frame: Frame,
    target: Callable[[float], RigidTransform],
    rate: np.ndarray,
    x_range: tuple[float, float],
    x_start: float,
    q_start: np.ndarray,
    step: float,
) -> AxisPath:
    """The joint path through `q_start` putting `tip_frame` at `target(x)` over `x_range`.

    rate: the target's spatial velocity per unit x, [ω; v] in the world frame at the tip (the
    task axis's z_C for a translation: [0; z_C]; for a turn about z_C through the tip: [z_C; 0]).
    Raises ValueError naming x where a pose has no solution on the branch or leaves the joint
    limits.
    """
    low, high = x_range
    count = max(int(math.ceil((high - low) / step)), 1) + 1
    spacing = (high - low) / (count - 1)
    xs = low + spacing * np.arange(count)
    context = plant.CreateDefaultContext()
    lower, upper = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    q = np.empty((count, plant.num_positions()))
    slope = np.empty_like(q)
    start = int(np.argmin(np.abs(xs - x_start)))

    def solve(i: int, seed: np.ndarray) -> np.ndarray:
        goal, guess = target(float(xs[i])), np.array(seed, dtype=float)
        for _ in range(NEWTON_ITERATIONS):
            plant.SetPositions(context, guess)
            now = plant.CalcRelativeTransform(context, plant.world_frame(), tip_frame)
            error = pose_error(goal, now)
            jacobian = _jacobian(plant, context, tip_frame)
            if np.max(np.abs(error)) < NEWTON_TOLERANCE:
                if np.any(guess < lower) or np.any(guess > upper):
                    raise ValueError(f"task axis path: x = {xs[i]:.6g} leaves the joint limits")
                slope[i] = np.linalg.solve(jacobian, rate)
                return guess
            guess = guess + np.linalg.solve(jacobian, error)
        raise ValueError(f"task axis path: no joint solution at x = {xs[i]:.6g}")

    q[start] = solve(start, q_start)
    for i in range(start + 1, count):
        q[i] = solve(i, q[i - 1])
    for i in range(start - 1, -1, -1):
        q[i] = solve(i, q[i + 1])
    return AxisPath(float(low), float(high), q, slope)


def _jacobian(plant: MultibodyPlant, context: Context, frame: Frame) -> np.ndarray:
    world = plant.world_frame()
    return plant.CalcJacobianSpatialVelocity(
        context, JacobianWrtVariable.kQDot, frame, np.zeros(3), world, world
    )


def target_rate(translation: bool, X_WC: RigidTransform) -> np.ndarray:
    """The task-axis target's spatial velocity per unit x ([ω; v], world): along z_C for a
    translation, about z_C through the tip (which lies on the axis) for a turn."""
    z_C = X_WC.rotation().col(2)
    zero = np.zeros(3)
    return np.concatenate([zero, z_C] if translation else [z_C, zero])


class AxisPathLookup(LeafSystem):
    """[x_c, v_c] -> the joint position command, looked up on the task axis's joint path.

    Input port: command (2): [x_c (m | rad), v_c (m/s | rad/s)]; the target is at
    x_c + v_c · lead_s, as TaskAxisTarget's.
    Output port: joint_positions (nq, rad): the state, which each control tick's periodic update
    sets to the path at the command (outside the path's range NaN, or with `clamp` the path's
    end); so, as Drake's differential IK integrator that it replaces, the command reaches the
    arm one control tick after the controller computed it. Between ticks x moves by at most
    what keeps every joint within max_joint_speed_rad_s and the tip within max_axis_speed
    (m/s | rad/s along the axis). `set_positions(context, q)` starts an episode at q (x then
    starts at the path's point nearest q).
    """

    def __init__(
        self,
        path: AxisPath,
        control_period_s: float,
        lead_s: float = 0.0,
        clamp: bool = False,
        max_joint_speed_rad_s: float = math.inf,
        max_axis_speed: float = math.inf,
    ) -> None:
        super().__init__()
        self._path = path
        self._lead_s = float(lead_s)
        self._clamp = clamp
        # The largest x step per tick at each grid point; between points the smaller of the two.
        steepest = np.max(np.abs(path.slope), axis=1)
        with np.errstate(divide="ignore"):
            rate = np.minimum(max_axis_speed, max_joint_speed_rad_s / steepest)
        self._max_step = rate * control_period_s
        self._command = self.DeclareVectorInputPort("command", 2)
        nq = path.q.shape[1]
        self._state = self.DeclareDiscreteState(nq)
        self._x = self.DeclareDiscreteState([math.nan])  # NaN: no previous tick to bound from
        self.DeclarePeriodicDiscreteUpdateEvent(control_period_s, 0.0, self._update)
        self.DeclareStateOutputPort("joint_positions", self._state)

    def _update(self, context: Context, state) -> None:
        x_c, v_c = self._command.Eval(context).tolist()
        path = self._path
        x = x_c + v_c * self._lead_s
        if self._clamp:
            x = min(max(x, path.x_min), path.x_max)
        previous = context.get_discrete_state(self._x).GetAtIndex(0)
        if path.x_min <= x <= path.x_max and path.x_min <= previous <= path.x_max:
            i = min(int((previous - path.x_min) / path.step), len(path.q) - 2)
            bound = min(self._max_step[i], self._max_step[i + 1])
            x = previous + min(max(x - previous, -bound), bound)
        state.get_mutable_vector(self._state).SetFromVector(path.positions(x))
        state.get_mutable_vector(self._x).SetAtIndex(0, x)

    def set_positions(self, context: Context, q: np.ndarray) -> None:
        nearest = int(np.argmin(np.sum((self._path.q - q) ** 2, axis=1)))
        context.get_mutable_discrete_state(self._state).SetFromVector(q)
        x = self._path.x_min + nearest * self._path.step
        context.get_mutable_discrete_state(self._x).SetAtIndex(0, x)
