"""Simulated wrist F/T sensor: a weld's reaction force -> the gravity-compensated sensor reading.

The sensor sits between a sensor body and a tool body joined by a weld. MultibodyPlant reports
the weld's reaction force F_CJc (`get_reaction_forces_output_port`, indexed by
int(joint.index())): the spatial force the weld applies on its child body (the tool), about the
origin of the child joint frame Jc (the sensor's measuring frame), expressed in Jc. It includes
the tool's weight and is one plant step old. For a tool at rest

    W_env + F_CJc + W_gravity = 0     =>   W_env = -F_CJc - W_gravity,

which is what a tool-weight compensated sensor reports: the wrench the environment exerts on the
tool, in the sensor frame. (Inertial forces of the tool are not compensated, as on a real sensor.)
On top of this truth the model adds a constant bias, seeded white noise and a first-order
low-pass, and holds the result at the sensor's sample period.

Wrench vectors are [Fx, Fy, Fz, Tx, Ty, Tz] in N and N·m (the order of station/hardware).
"""

# No `from __future__ import annotations` here: FtSensorConfig is a Scenario section, and
# yaml_load_typed needs real field types.
import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import Joint
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

STANDARD_GRAVITY_W = np.array([0.0, 0.0, -9.81])
_FORCE_FIRST = np.array([3, 4, 5, 0, 1, 2])


# --------------------------------------------------------------------------------------------
# Pure math
# --------------------------------------------------------------------------------------------


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b for 3-vectors (np.cross's call overhead dominates on such small arrays, once per
    sensor sample)."""
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def tool_weight_wrench(
    R_SW: np.ndarray, mass_kg: float, p_SCm_S: np.ndarray, gravity_W: np.ndarray
) -> np.ndarray:
    """Wrench of the tool's weight about the sensor-frame origin, expressed in the sensor frame S.

    R_SW: rotation from world to sensor frame (3x3); p_SCm_S: the tool's centre of mass in S.
    """
    f = R_SW @ (mass_kg * np.asarray(gravity_W, dtype=float))
    wrench = np.empty(6)
    wrench[:3] = f
    wrench[3:] = cross3(p_SCm_S, f)
    return wrench


def environment_wrench_from_reaction(reaction_S: np.ndarray, weight_S: np.ndarray) -> np.ndarray:
    """W_env = -F_reaction - W_weight (tool at rest); all [F, T] in the sensor frame."""
    return -np.asarray(reaction_S, dtype=float) - np.asarray(weight_S, dtype=float)


def spatial_force_to_wrench(force: SpatialForce) -> np.ndarray:
    """Drake's SpatialForce (rotational first) -> [Fx, Fy, Fz, Tx, Ty, Tz]."""
    return force.get_coeffs()[_FORCE_FIRST]


def lowpass_alpha(cutoff_hz: float, sample_period_s: float) -> float:
    """Smoothing factor of y += α (u - y), the exact discretisation of a first-order low-pass
    (pole at -2π f_c) under a zero-order hold; 1 (no filtering) for a cutoff of 0."""
    if cutoff_hz <= 0.0:
        return 1.0
    return 1.0 - math.exp(-2.0 * math.pi * cutoff_hz * sample_period_s)


def noise_table(
    seed: int, iteration: int, n_samples: int, force_std: float, torque_std: float
) -> np.ndarray:
    """(n_samples, 6) Gaussian noise for one iteration, reproducible from (seed, iteration)."""
    rng = np.random.default_rng([int(seed), int(iteration)])
    scale = np.array([force_std] * 3 + [torque_std] * 3)
    return rng.standard_normal((n_samples, 6)) * scale


# --------------------------------------------------------------------------------------------
# Configuration and the LeafSystem
# --------------------------------------------------------------------------------------------


@dataclass
class FtSensorConfig:
    """The simulated sensor (SI units; the station's `ft_sensor` section).

    sample_period_s: the sensor's output period (s).
    force_noise_std_N / torque_noise_std_Nm: white Gaussian noise σ per axis (0 = none).
    noise_seed: base seed; iteration k draws its noise from seed (noise_seed, k).
    force_bias_N / torque_bias_Nm: constant offsets in the sensor frame.
    lowpass_cutoff_hz: first-order low-pass corner (0 = no filter).
    noise_table_samples: the noise repeats after this many samples.
    """

    sample_period_s: float = 0.002
    force_noise_std_N: float = 0.0
    torque_noise_std_Nm: float = 0.0
    noise_seed: int = 0
    force_bias_N: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    torque_bias_Nm: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    lowpass_cutoff_hz: float = 0.0
    noise_table_samples: int = 8192

    @property
    def bias(self) -> np.ndarray:
        return np.concatenate([self.force_bias_N, self.torque_bias_Nm]).astype(float)

    def validate(self) -> None:
        """Raises ValueError '<field>: got <value>, accepted <what>' for the first bad field."""
        if not (math.isfinite(self.sample_period_s) and self.sample_period_s > 0.0):
            raise ValueError(f"sample_period_s: got {self.sample_period_s}, accepted a number > 0")
        for name in ("force_noise_std_N", "torque_noise_std_Nm", "lowpass_cutoff_hz"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name}: got {value}, accepted a finite number >= 0")
        for name in ("force_bias_N", "torque_bias_Nm"):
            vector = getattr(self, name)
            if len(vector) != 3 or not all(math.isfinite(v) for v in vector):
                raise ValueError(f"{name}: got {vector}, accepted 3 finite numbers")
        if self.noise_table_samples < 1:
            got = self.noise_table_samples
            raise ValueError(f"noise_table_samples: got {got}, accepted an integer >= 1")


class FtSensorModel(LeafSystem):
    """Wrist F/T sensor on the weld `sensor_joint` (parent: sensor body, child: tool).

    Input ports:
        reaction_forces (abstract list of SpatialForce): the plant's reaction forces output.
        plant_state (nq + nv): the plant's state [q; v] (its state output), for the tool's
            orientation. (Not the plant's body poses output: a list of every body's pose costs
            more to hand to Python every sample than the tool's pose does to compute here.)
    Output ports:
        wrench (6): [F (N), T (N·m)] of the environment on the tool in the sensor frame, tool
            weight compensated, with bias, noise and low-pass, held at the sample period.
        wrench_ideal (6): the same compensated wrench without bias, noise, filter or sampling
            (for tests and plots; no controller may use it).
    State: the filtered wrench (6) and the sample counter (1). Parameter: the noise table of the
    current iteration (`draw_noise`).
    """

    def __init__(
        self,
        plant: MultibodyPlant,
        sensor_joint: Joint,
        config: FtSensorConfig,
        gravity_W: np.ndarray | None = None,
    ) -> None:
        super().__init__()
        config.validate()
        self._config = config
        self._joint_index = int(sensor_joint.index())
        tool = sensor_joint.child_body()
        self._tool = tool
        # Scratch context of the plant: the state is written into it per sample.
        self._plant = plant
        self._plant_context = plant.CreateDefaultContext()
        # The measuring frame Jc is the weld's frame on the tool; the tool's default spatial
        # inertia gives its mass and CoM, re-expressed in Jc.
        X_BJc = sensor_joint.frame_on_child().GetFixedPoseInBodyFrame()
        self._X_BJc = X_BJc
        inertia = tool.default_spatial_inertia()
        self._mass = float(inertia.get_mass())
        self._p_JcCm = X_BJc.inverse() @ inertia.get_com()
        self._gravity = (
            np.asarray(gravity_W, dtype=float)
            if gravity_W is not None
            else np.asarray(plant.gravity_field().gravity_vector(), dtype=float)
        )
        self._alpha = lowpass_alpha(config.lowpass_cutoff_hz, config.sample_period_s)
        # Per-sample constants as floats (see `_compensated`): R_JcB (so R_SW = R_JcB R_WBᵀ), the
        # tool's weight in the world, its centre of mass in Jc and the bias.
        self._R_JcB_rows = X_BJc.rotation().matrix().T.tolist()
        self._weight_W_list = (self._mass * self._gravity).tolist()
        self._p_JcCm_list = np.asarray(self._p_JcCm, dtype=float).tolist()
        self._bias_list = config.bias.tolist()
        self._reaction = self.DeclareAbstractInputPort(
            "reaction_forces", AbstractValue.Make([SpatialForce()])
        )
        self._state = self.DeclareVectorInputPort("plant_state", plant.num_multibody_states())
        self._noise_index = self.DeclareAbstractParameter(
            AbstractValue.Make(np.zeros((config.noise_table_samples, 6)))
        )
        self._filtered = self.DeclareDiscreteState(6)
        self._counter = self.DeclareDiscreteState(1)
        self.DeclarePeriodicDiscreteUpdateEvent(config.sample_period_s, 0.0, self._sample)
        self.DeclareStateOutputPort("wrench", self._filtered)
        self.DeclareVectorOutputPort(
            "wrench_ideal",
            6,
            self._calc_ideal,
            prerequisites_of_calc={self._reaction.ticket(), self._state.ticket()},
        )

    @property
    def tool_mass_kg(self) -> float:
        return self._mass

    def draw_noise(self, context: Context, iteration: int) -> None:
        """Draw this iteration's noise (from the configured seed and the iteration number)."""
        c = self._config
        table = noise_table(
            c.noise_seed,
            iteration,
            c.noise_table_samples,
            c.force_noise_std_N,
            c.torque_noise_std_Nm,
        )
        context.get_mutable_abstract_parameter(self._noise_index).set_value(table)

    def quiet(self, context: Context) -> None:
        """No noise until the next `draw_noise` or `restart_noise` (bias and filter kept)."""
        table = context.get_abstract_parameter(self._noise_index).get_value()
        context.get_mutable_abstract_parameter(self._noise_index).set_value(np.zeros_like(table))

    def restart_noise(self, context: Context, iteration: int, samples_taken: int) -> None:
        """This iteration's noise (`draw_noise`), the sample counter set as if its trial had
        taken `samples_taken` samples already; the filter state is kept."""
        self.draw_noise(context, iteration)
        context.SetDiscreteState(self._counter, np.full(1, float(samples_taken)))

    def reset(self, context: Context, wrench: np.ndarray | None = None) -> None:
        """Restart the sample counter and set the filter state (zero wrench by default)."""
        start = np.zeros(6) if wrench is None else np.asarray(wrench, dtype=float)
        context.SetDiscreteState(self._filtered, start)
        context.SetDiscreteState(self._counter, np.zeros(1))

    def compensated_wrench(self, context: Context) -> np.ndarray:
        """The truth: environment wrench on the tool in the sensor frame (no sensor errors)."""
        return np.array(self._compensated(context))

    def _compensated(self, context: Context) -> list[float]:
        """compensated_wrench on Python floats: environment_wrench_from_reaction with
        tool_weight_wrench for R_SW = (R_WB R_BJc)ᵀ, inlined. It runs every sample with the caches
        cold from the plant's contact solve, where each numpy call costs microseconds."""
        r = self._reaction.Eval(context)[self._joint_index].get_coeffs().tolist()  # [T; F]
        plant, plant_context = self._plant, self._plant_context
        plant.SetPositionsAndVelocities(plant_context, self._state.Eval(context))
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = (
            self._tool.EvalPoseInWorld(plant_context).rotation().matrix().tolist()
        )
        gx, gy, gz = self._weight_W_list
        bx = r00 * gx + r10 * gy + r20 * gz  # the weight in the tool frame: R_WBᵀ (m g)
        by = r01 * gx + r11 * gy + r21 * gz
        bz = r02 * gx + r12 * gy + r22 * gz
        (a0, a1, a2), (b0, b1, b2), (c0, c1, c2) = self._R_JcB_rows
        fx = a0 * bx + a1 * by + a2 * bz
        fy = b0 * bx + b1 * by + b2 * bz
        fz = c0 * bx + c1 * by + c2 * bz
        px, py, pz = self._p_JcCm_list
        return [
            -r[3] - fx,
            -r[4] - fy,
            -r[5] - fz,
            -r[0] - (py * fz - pz * fy),
            -r[1] - (pz * fx - px * fz),
            -r[2] - (px * fy - py * fx),
        ]

    def _calc_ideal(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._compensated(context))

    def _sample(self, context: Context, discrete_state: DiscreteValues) -> None:
        k = int(context.get_discrete_state(self._counter).GetAtIndex(0))
        table = context.get_abstract_parameter(self._noise_index).get_value()
        noise = table[k % len(table)].tolist()
        previous = context.get_discrete_state(self._filtered).get_value().tolist()
        alpha = self._alpha
        # measured = truth + bias + noise, then the low-pass y += α (measured - y), per element.
        truth = self._compensated(context)
        filtered = [
            y + alpha * (c + b + n - y)
            for y, c, b, n in zip(previous, truth, self._bias_list, noise, strict=True)
        ]
        discrete_state.set_value(self._filtered, filtered)
        discrete_state.get_mutable_vector(self._counter).SetAtIndex(0, k + 1.0)
