"""Switch mechanics of the switch box: force laws as plain functions and one LeafSystem.

The model file `models/switch_box/switch_box.sdf` carries only bodies, joints, limits, damping
and contact geometry. Everything a switch *feels like* lives here: the push buttons' preloaded
spring with its tactile dip, the selector knob's over-centre detent, and the emergency stop's
spring, latch and twist-to-release. `SwitchBoxMechanics` reads the state of the switch box's
model instance and outputs the generalized forces of the switch joints, to be fed into the
MultibodyPlant's `applied_generalized_force` input (`add_switch_box_mechanics` does the wiring).

Sign conventions (the SDF's): every prismatic switch joint has its axis into the panel, so its
position is the press depth (m, 0 at rest); the knob and the e-stop head turn about the same
inward axis, positive clockwise seen from the front (rad, 0 at rest). Each force law returns the
*resistance* of the device: the force (N) or torque (N·m) it exerts on whatever presses or turns
it, positive when it pushes back towards rest. The joint's generalized force is its negative.

The laws also contain penalty end stops, so that a plant without joint limits (the reduced
model, a table F(x) made from these functions) sees the hard stops too; in the MultibodyPlant the
SDF's joint limits (rigid SAP constraints) do the real stopping, the penalties barely engage. The
penalty stiffnesses are bounded by the explicit-force stability limit k < 4 m / dt² of the
lightest part at dt = 2 ms, because applied generalized forces are not treated implicitly. The
joints' damping (implicit) widens that to k dt² < 4 m + 2 c dt, which holds every law at the
station's 4 ms step with the model file's damping, except the datasheet e-stop's stiff latched law:
its preset carries more push damping (`apply_switch_damping` puts it in the plant).

Presets ("paper" / "datasheet", shared/design/PHYSICAL_DATA.md, "Switch box") differ in the knob
detent and the e-stop's latching force and reset torque; the push buttons are the same in both
(the XB4 datasheet and the paper agree on them). Values marked "assumed" there are assumed here.
"""

import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import Joint, ModelInstanceIndex
from pydrake.systems.framework import (
    BasicVector,
    Context,
    DiagramBuilder,
    DiscreteValues,
    LeafSystem,
)

PAPER = "paper"
DATASHEET = "datasheet"
PRESETS = (PAPER, DATASHEET)

#: E-stop latch states (the discrete state of SwitchBoxMechanics).
UNLATCHED = 0  # free: the spring holds the head up; pushing past the trigger latches it
LATCHED = 1  # the catch holds the head down at the latched depth
RELEASED = 2  # twisted past the reset angle: the spring pushes the head up; re-arms once the
#               twist has sprung back below the re-arm angle (the hysteresis)

#: Joint names in switch_box.sdf, in the order of the `switch_positions` output.
BUTTON_1_JOINT = "button_1_press"
BUTTON_2_JOINT = "button_2_press"
KNOB_JOINT = "knob_turn"
ESTOP_PUSH_JOINT = "estop_push"
ESTOP_TWIST_JOINT = "estop_twist"
SWITCH_JOINTS = (BUTTON_1_JOINT, BUTTON_2_JOINT, KNOB_JOINT, ESTOP_PUSH_JOINT, ESTOP_TWIST_JOINT)

#: Order of the `switch_state` output vector.
SWITCH_STATE_NAMES = (
    "button_1.pressed",
    "button_2.pressed",
    "knob.position_index",
    "estop.latched",
    "estop.latch_state",
)


def _require(ok: bool, what: str) -> None:
    if not ok:
        raise ValueError(what)


# --------------------------------------------------------------------------------------------
# Parameters
# --------------------------------------------------------------------------------------------


@dataclass
class ButtonParams:
    """Momentary (auto reset) push button, Schneider XB4 class (m, N)."""

    travel_m: float = 4.3e-3  # total travel, hard stop (datasheet)
    preload_N: float = 2.5  # spring force at rest (assumed)
    stiffness_N_per_m: float = 500.0  # spring rate, 0.5 N/mm (assumed): 3.8 N at 2.6 mm
    dip_depth_m: float = 2.6e-3  # centre of the tactile dip: where the NO contact closes
    dip_force_N: float = 0.4  # depth of the dip (assumed)
    dip_width_m: float = 0.15e-3  # standard deviation of the Gaussian dip (assumed)
    pressed_depth_m: float = 2.6e-3  # `pressed` when at least this deep (NO closes, datasheet)
    stop_stiffness_N_per_m: float = 5.0e3  # penalty end stops (see the module docstring)

    def validate(self) -> None:
        _require(self.travel_m > 0.0, f"button.travel_m must be > 0, got {self.travel_m}")
        _require(self.preload_N >= 0.0, f"button.preload_N must be >= 0, got {self.preload_N}")
        _require(self.stiffness_N_per_m >= 0.0, "button.stiffness_N_per_m must be >= 0")
        _require(self.dip_width_m > 0.0, "button.dip_width_m must be > 0")
        _require(
            0.0 < self.pressed_depth_m <= self.travel_m,
            f"button.pressed_depth_m must be in (0, travel_m], got {self.pressed_depth_m}",
        )


@dataclass
class KnobParams:
    """Two-position stay-put selector, XB4BD21 class (rad, N·m).

    Detent: τ = τ_pk sin(2π (θ + θ_o) / (throw + 2 θ_o)) for θ in [0, throw]. With the
    over-travel θ_o = 0 this is the plain τ_pk sin(2πθ/90°); θ_o > 0 puts the detent's rest
    points just beyond the end stops, so the knob is held against a stop with a small torque
    (τ_pk sin(2π θ_o / (throw + 2 θ_o)), 0.039 N·m for the paper preset) instead of floating.
    """

    throw_rad: float = math.pi / 2  # 90°, two positions (datasheet)
    peak_torque_Nm: float = 0.20  # τ_pk: "paper" 0.20 (≈ 0.91 N·m/rad), "datasheet" 0.14
    overtravel_rad: float = math.radians(3.0)  # θ_o (assumed)
    stop_stiffness_Nm_per_rad: float = 2.0  # penalty end stops

    def validate(self) -> None:
        _require(self.throw_rad > 0.0, "knob.throw_rad must be > 0")
        _require(self.peak_torque_Nm >= 0.0, "knob.peak_torque_Nm must be >= 0")
        _require(
            0.0 <= self.overtravel_rad < self.throw_rad / 2,
            "knob.overtravel_rad must be in [0, throw_rad / 2)",
        )


@dataclass
class EStopParams:
    """Mushroom emergency stop, push to latch, twist to release (m, N, rad, N·m).

    Push spring (linear, preloaded): F = preload + k q, with k chosen so that F = latching force
    at the trigger depth. Latched: the catch holds the head at `latched_depth_m`; pushed deeper,
    the resistance ramps linearly from 0 there to the full spring force at the stroke (the catch's
    give, which keeps the explicit force law smooth); pulled up, a stiff catch spring holds it.
    Twist spring: τ = twist preload + k_t φ with k_t chosen so that τ = reset torque at the
    reset angle.
    """

    stroke_m: float = 4.3e-3  # total stroke, hard stop (XB4BS8445: 4.3 mm; IDEC: 4.5 mm)
    trigger_depth_m: float = 3.9e-3  # latches when pushed at least this deep (assumed)
    latched_depth_m: float = 3.2e-3  # where the latched head rests (assumed)
    preload_N: float = 0.7  # spring force at rest (assumed)
    latching_force_N: float = 8.0  # spring force at the trigger: "paper" 8 N, "datasheet" 44 N
    catch_stiffness_N_per_m: float = 2.0e4  # holds the latched head down
    stop_stiffness_N_per_m: float = 2.0e4  # penalty end stops
    twist_max_rad: float = math.radians(45.0)  # twist end stop
    reset_angle_rad: float = math.radians(35.0)  # releases the latch (assumed, 30-45°)
    rearm_angle_rad: float = math.radians(10.0)  # latchable again below this twist (assumed)
    twist_preload_Nm: float = 0.01  # twist spring torque at 0 (assumed)
    reset_torque_Nm: float = 0.05  # twist torque at the reset angle: "paper" 0.05, "datasheet" 0.16
    twist_stop_stiffness_Nm_per_rad: float = 1.0  # penalty end stops
    #: Damping of the push joint (N·s/m) where the model file's (8 N·s/m) is not enough; None
    #: keeps the file's. Apply it with `apply_switch_damping` before the plant is finalized.
    push_damping_N_s_per_m: float | None = None

    @property
    def stiffness_N_per_m(self) -> float:
        """Push spring rate k (N/m): F(trigger) = latching force."""
        return (self.latching_force_N - self.preload_N) / self.trigger_depth_m

    @property
    def twist_stiffness_Nm_per_rad(self) -> float:
        """Twist spring rate k_t (N·m/rad): τ(reset angle) = reset torque."""
        return (self.reset_torque_Nm - self.twist_preload_Nm) / self.reset_angle_rad

    def validate(self) -> None:
        _require(
            0.0 < self.latched_depth_m < self.trigger_depth_m < self.stroke_m,
            "estop depths must satisfy 0 < latched_depth_m < trigger_depth_m < stroke_m, got "
            f"{self.latched_depth_m}, {self.trigger_depth_m}, {self.stroke_m}",
        )
        _require(
            0.0 <= self.preload_N <= self.latching_force_N,
            "estop forces must satisfy 0 <= preload_N <= latching_force_N",
        )
        _require(
            0.0 < self.rearm_angle_rad < self.reset_angle_rad < self.twist_max_rad,
            "estop angles must satisfy 0 < rearm_angle_rad < reset_angle_rad < twist_max_rad",
        )
        _require(
            0.0 <= self.twist_preload_Nm <= self.reset_torque_Nm,
            "estop torques must satisfy 0 <= twist_preload_Nm <= reset_torque_Nm",
        )
        _require(
            self.push_damping_N_s_per_m is None or self.push_damping_N_s_per_m > 0.0,
            f"estop.push_damping_N_s_per_m must be > 0 or null, got {self.push_damping_N_s_per_m}",
        )


def knob_preset(preset: str) -> KnobParams:
    """The knob of a preset: τ_pk 0.20 N·m ("paper", Table II ratio) or 0.14 N·m (XB4BD21)."""
    _require(preset in PRESETS, f"preset must be one of {PRESETS}, got {preset!r}")
    return KnobParams(peak_torque_Nm=0.20 if preset == PAPER else 0.14)


def estop_preset(preset: str) -> EStopParams:
    """The e-stop of a preset.

    "paper": a low-force type (IDEC-like) matching the paper's ≈ 1831 N/m: 8 N at the trigger,
    0.05 N·m reset torque. "datasheet": XB4BS8445's 44 N latching force, with IDEC's 0.16 N·m
    reset torque and a high preload (30 N, assumed) as snap-action heads have. Its latched law
    is stiff (the catch's give: 41.5 N over 1.1 mm, 37.7 kN/m), which the file's push damping
    does not hold at the station's 4 ms plant step: a free latched head went round a numerical
    cycle 1.8-3.7 mm deep. An explicit spring k with implicit damping c on a mass m is stable for
    k dt² < 4 m + 2 c dt; with the head and stem's 0.06 kg that asks for c > 45 N·s/m (32 still
    cycled, 48 settled), so 50 (1-2 % of the push force at 10 mm/s).
    """
    _require(preset in PRESETS, f"preset must be one of {PRESETS}, got {preset!r}")
    if preset == PAPER:
        return EStopParams(
            preload_N=0.7, latching_force_N=8.0, twist_preload_Nm=0.01, reset_torque_Nm=0.05
        )
    return EStopParams(
        preload_N=30.0,
        latching_force_N=44.0,
        twist_preload_Nm=0.08,
        reset_torque_Nm=0.16,
        push_damping_N_s_per_m=50.0,
    )


@dataclass
class SwitchBoxConfig:
    """Configuration of SwitchBoxMechanics.

    `preset` selects the knob and e-stop parameters unless `knob` / `estop` are given
    explicitly. (No `from __future__ import annotations` in this module: Drake's
    yaml_load_typed needs the real types of these fields.)
    """

    preset: str = PAPER
    button: ButtonParams = field(default_factory=ButtonParams)
    knob: KnobParams | None = None
    estop: EStopParams | None = None
    latch_update_period_s: float = 1e-3  # how often the e-stop latch state machine runs
    estop_initially_latched: bool = False

    def resolved_knob(self) -> KnobParams:
        return self.knob if self.knob is not None else knob_preset(self.preset)

    def resolved_estop(self) -> EStopParams:
        return self.estop if self.estop is not None else estop_preset(self.preset)

    def validate(self) -> None:
        _require(self.preset in PRESETS, f"preset must be one of {PRESETS}, got {self.preset!r}")
        _require(self.latch_update_period_s > 0.0, "latch_update_period_s must be > 0")
        self.button.validate()
        self.resolved_knob().validate()
        self.resolved_estop().validate()


# --------------------------------------------------------------------------------------------
# Force laws (plain functions; scalars or numpy arrays in, same shape out)
# --------------------------------------------------------------------------------------------


def _penalty_stops(x: np.ndarray, upper: float, stiffness: float) -> np.ndarray:
    """Resistance of stiff stops at 0 and `upper`: negative above rest, positive past upper."""
    return stiffness * (np.minimum(x, 0.0) + np.maximum(x - upper, 0.0))


def button_force(depth_m: float | np.ndarray, p: ButtonParams) -> float | np.ndarray:
    """Resistance (N) of a push button pressed to `depth_m` (m).

    F = preload + k q - A exp(-(q - q_dip)² / (2 w²)) + end stops. The preload acts from rest
    on: at q = 0 the cap already pushes back with `preload_N` (held by the top stop).
    """
    q = np.asarray(depth_m, dtype=float)
    spring = p.preload_N + p.stiffness_N_per_m * q
    dip = p.dip_force_N * np.exp(-0.5 * ((q - p.dip_depth_m) / p.dip_width_m) ** 2)
    f = spring - dip + _penalty_stops(q, p.travel_m, p.stop_stiffness_N_per_m)
    return float(f) if f.ndim == 0 else f


def knob_torque(angle_rad: float | np.ndarray, p: KnobParams) -> float | np.ndarray:
    """Resistance (N·m) of the selector knob at `angle_rad` (rad): the detent plus end stops.

    Positive between 0 and throw/2 (turns the knob back to 0), zero at throw/2 (over centre),
    negative beyond (snaps it on to the throw). Outside [0, throw] the detent keeps its boundary
    value and the penalty stop adds on.
    """
    theta = np.asarray(angle_rad, dtype=float)
    inside = np.clip(theta, 0.0, p.throw_rad)
    period = p.throw_rad + 2.0 * p.overtravel_rad
    detent = p.peak_torque_Nm * np.sin(2.0 * math.pi * (inside + p.overtravel_rad) / period)
    tau = detent + _penalty_stops(theta, p.throw_rad, p.stop_stiffness_Nm_per_rad)
    return float(tau) if tau.ndim == 0 else tau


def estop_spring_force(depth_m: float | np.ndarray, p: EStopParams) -> float | np.ndarray:
    """Force (N) of the e-stop's return spring alone: preload + k q."""
    f = p.preload_N + p.stiffness_N_per_m * np.asarray(depth_m, dtype=float)
    return float(f) if f.ndim == 0 else f


def estop_push_force(
    depth_m: float | np.ndarray, latch_state: int, p: EStopParams
) -> float | np.ndarray:
    """Resistance (N) of the e-stop head pressed to `depth_m` (m) in `latch_state`.

    UNLATCHED / RELEASED: the return spring (plus end stops). LATCHED: zero at the latched depth,
    the catch spring pulling it back in above it, and a linear ramp to the full spring force at
    the stroke below it (see EStopParams).
    """
    q = np.asarray(depth_m, dtype=float)
    spring = p.preload_N + p.stiffness_N_per_m * q
    if latch_state == LATCHED:
        ramp = np.clip((q - p.latched_depth_m) / (p.stroke_m - p.latched_depth_m), 0.0, 1.0)
        catch = p.catch_stiffness_N_per_m * np.minimum(q - p.latched_depth_m, 0.0)
        f = spring * ramp + catch
    else:
        f = spring
    f = f + _penalty_stops(q, p.stroke_m, p.stop_stiffness_N_per_m)
    return float(f) if f.ndim == 0 else f


def estop_twist_torque(angle_rad: float | np.ndarray, p: EStopParams) -> float | np.ndarray:
    """Resistance (N·m) of the e-stop head twisted to `angle_rad` (rad): spring plus end stops.

    The twist spring acts in every latch state, so the head always springs back to 0.
    """
    phi = np.asarray(angle_rad, dtype=float)
    inside = np.clip(phi, 0.0, p.twist_max_rad)
    tau = p.twist_preload_Nm + p.twist_stiffness_Nm_per_rad * inside
    tau = tau + _penalty_stops(phi, p.twist_max_rad, p.twist_stop_stiffness_Nm_per_rad)
    return float(tau) if tau.ndim == 0 else tau


def estop_latch_next(latch_state: int, depth_m: float, twist_rad: float, p: EStopParams) -> int:
    """One step of the e-stop latch state machine.

    UNLATCHED -> LATCHED when pushed to the trigger depth (and not held twisted past the reset
    angle, which blocks the catch); LATCHED -> RELEASED when twisted past the reset angle;
    RELEASED -> UNLATCHED once the twist is back below the re-arm angle. The gap between the
    reset and re-arm angles is the hysteresis that keeps the latch from chattering.
    """
    if latch_state == UNLATCHED:
        if depth_m >= p.trigger_depth_m and twist_rad < p.reset_angle_rad:
            return LATCHED
        return UNLATCHED
    if latch_state == LATCHED:
        return RELEASED if twist_rad >= p.reset_angle_rad else LATCHED
    if latch_state == RELEASED:
        return UNLATCHED if twist_rad < p.rearm_angle_rad else RELEASED
    raise ValueError(f"unknown e-stop latch state {latch_state}")


def knob_position_index(angle_rad: float, p: KnobParams) -> int:
    """0 or 1: the position the selector's contacts report (switches over at throw/2)."""
    return 1 if angle_rad >= 0.5 * p.throw_rad else 0


# --------------------------------------------------------------------------------------------
# Scalar fast paths (used by the LeafSystem, twice per plant step)
# --------------------------------------------------------------------------------------------
#
# The numpy laws above are the reference (tests, tables, the reduced model). A plant step needs
# five scalar values, where numpy's per-call overhead (0-d arrays, np.clip, np.asarray) costs
# ~20 µs a step; these evaluate the same expressions, in the same order, with floats and the math
# module. `SwitchLaws` holds each law's constants, read once from the parameters.


class SwitchLaws:
    """The five force laws and the latch state machine of one configuration, on Python floats.

    Same formulas and operation order as button_force, knob_torque, estop_push_force,
    estop_twist_torque and estop_latch_next; only numpy's exp/sin and libm's may differ in the
    last bit.
    """

    def __init__(self, button: ButtonParams, knob: KnobParams, estop: EStopParams) -> None:
        b, k, e = button, knob, estop
        self._button = (
            b.preload_N, b.stiffness_N_per_m, b.dip_force_N, b.dip_depth_m, b.dip_width_m,
            b.travel_m, b.stop_stiffness_N_per_m,
        )  # fmt: skip
        self._knob = (
            k.throw_rad, k.overtravel_rad, k.throw_rad + 2.0 * k.overtravel_rad, k.peak_torque_Nm,
            k.stop_stiffness_Nm_per_rad,
        )  # fmt: skip
        self._push = (
            e.preload_N, e.stiffness_N_per_m, e.latched_depth_m, e.stroke_m - e.latched_depth_m,
            e.catch_stiffness_N_per_m, e.stroke_m, e.stop_stiffness_N_per_m,
        )  # fmt: skip
        self._twist = (
            e.twist_max_rad, e.twist_preload_Nm, e.twist_stiffness_Nm_per_rad,
            e.twist_stop_stiffness_Nm_per_rad,
        )  # fmt: skip
        self._latch = (e.trigger_depth_m, e.reset_angle_rad, e.rearm_angle_rad)
        self.button_pressed_depth_m = b.pressed_depth_m
        self.knob_half_throw_rad = 0.5 * k.throw_rad

    def button(self, q: float) -> float:
        preload, stiffness, dip_force, dip_depth, dip_width, travel, stop = self._button
        spring = preload + stiffness * q
        z = (q - dip_depth) / dip_width
        dip = dip_force * math.exp(-0.5 * (z * z))
        return spring - dip + stop * (min(q, 0.0) + max(q - travel, 0.0))

    def knob(self, theta: float) -> float:
        throw, overtravel, period, peak, stop = self._knob
        inside = min(max(theta, 0.0), throw)
        detent = peak * math.sin(2.0 * math.pi * (inside + overtravel) / period)
        return detent + stop * (min(theta, 0.0) + max(theta - throw, 0.0))

    def estop_push(self, q: float, latch_state: int) -> float:
        preload, stiffness, latched, give, catch_k, stroke, stop = self._push
        spring = preload + stiffness * q
        if latch_state == LATCHED:
            ramp = min(max((q - latched) / give, 0.0), 1.0)
            f = spring * ramp + catch_k * min(q - latched, 0.0)
        else:
            f = spring
        return f + stop * (min(q, 0.0) + max(q - stroke, 0.0))

    def estop_twist(self, phi: float) -> float:
        twist_max, preload, stiffness, stop = self._twist
        tau = preload + stiffness * min(max(phi, 0.0), twist_max)
        return tau + stop * (min(phi, 0.0) + max(phi - twist_max, 0.0))

    def latch_next(self, latch_state: int, depth_m: float, twist_rad: float) -> int:
        trigger, reset, rearm = self._latch
        if latch_state == UNLATCHED:
            return LATCHED if depth_m >= trigger and twist_rad < reset else UNLATCHED
        if latch_state == LATCHED:
            return RELEASED if twist_rad >= reset else LATCHED
        if latch_state == RELEASED:
            return UNLATCHED if twist_rad < rearm else RELEASED
        raise ValueError(f"unknown e-stop latch state {latch_state}")


# --------------------------------------------------------------------------------------------
# The LeafSystem
# --------------------------------------------------------------------------------------------


class SwitchBoxMechanics(LeafSystem):
    """Springs, detents and the e-stop latch of one switch box in a MultibodyPlant.

    Input port:
      `switch_box_state`: the state [q; v] of the switch box's model instance, i.e.
          `plant.get_state_output_port(switch_box_instance)` (m, rad, m/s, rad/s).
    Output ports:
      `generalized_force` (plant.num_velocities()): the switch joints' generalized forces
          (N on the press joints, N·m on the knob and twist joints), zero at every other joint;
          connect to `plant.get_applied_generalized_force_input_port()` (or sum it there with an
          Adder if something else applies generalized forces too).
      `switch_state` (5): SWITCH_STATE_NAMES = [button_1.pressed, button_2.pressed,
          knob.position_index, estop.latched, estop.latch_state] (0/1 flags, index 0/1, latch
          state UNLATCHED/LATCHED/RELEASED = 0/1/2).
      `button_1.pressed`, `button_2.pressed`, `knob.position_index`, `estop.latched` (1 each):
          the same values as named ports.
      `switch_positions` (5): [button_1 depth m, button_2 depth m, knob angle rad,
          estop depth m, estop twist rad].
    State: one discrete value, the e-stop latch state, updated every `latch_update_period_s`.

    No output depends on time or on anything but the input and the latch state, and the
    plant's state output has no direct feedthrough, so plant -> mechanics -> plant is not an
    algebraic loop (the ports declare exactly these prerequisites).
    """

    def __init__(
        self,
        plant: MultibodyPlant,
        switch_box_instance: ModelInstanceIndex,
        config: SwitchBoxConfig | None = None,
    ) -> None:
        super().__init__()
        config = config if config is not None else SwitchBoxConfig()
        config.validate()
        self._config = config
        self._button = config.button
        self._knob = config.resolved_knob()
        self._estop = config.resolved_estop()
        self._nv_full = plant.num_velocities()
        self._instance = switch_box_instance

        joints = [plant.GetJointByName(name, switch_box_instance) for name in SWITCH_JOINTS]
        self._check_limits(joints)
        self._check_damping(joints[SWITCH_JOINTS.index(ESTOP_PUSH_JOINT)])
        # Where each switch joint's q and v sit in the instance's state vector [q_i; v_i]: map
        # the joints' plant-wide indices through the plant's own instance selection.
        nq_i = plant.num_positions(switch_box_instance)
        q_order = plant.GetPositionsFromArray(
            switch_box_instance, np.arange(plant.num_positions(), dtype=float)
        ).astype(int)
        v_order = plant.GetVelocitiesFromArray(
            switch_box_instance, np.arange(plant.num_velocities(), dtype=float)
        ).astype(int)
        self._iq = np.array([list(q_order).index(j.position_start()) for j in joints])
        self._iv = np.array([nq_i + list(v_order).index(j.velocity_start()) for j in joints])
        self._v_full = np.array([j.velocity_start() for j in joints])
        # Per-step fast path: plain-int rows and float laws, and a scratch force vector whose
        # other entries stay zero (SetFromVector copies it out).
        self._laws = SwitchLaws(self._button, self._knob, self._estop)
        self._rows_q = [int(i) for i in self._iq]
        self._rows_v_full = [int(i) for i in self._v_full]
        self._tau = np.zeros(self._nv_full)

        self._state_in = self.DeclareVectorInputPort(
            "switch_box_state", nq_i + plant.num_velocities(switch_box_instance)
        )
        self._latch_index = self.DeclareDiscreteState(
            np.array([float(LATCHED if config.estop_initially_latched else UNLATCHED)])
        )
        self.DeclarePeriodicDiscreteUpdateEvent(
            config.latch_update_period_s, 0.0, self._update_latch
        )
        prerequisites = {self._state_in.ticket(), self.xd_ticket()}
        self.DeclareVectorOutputPort(
            "generalized_force",
            self._nv_full,
            self._calc_generalized_force,
            prerequisites_of_calc=prerequisites,
        )
        self.DeclareVectorOutputPort(
            "switch_state",
            len(SWITCH_STATE_NAMES),
            self._calc_switch_state,
            prerequisites_of_calc=prerequisites,
        )
        for i, name in enumerate(SWITCH_STATE_NAMES[:4]):
            self.DeclareVectorOutputPort(
                name,
                1,
                lambda context, output, i=i: output.SetAtIndex(0, self._switch_state(context)[i]),
                prerequisites_of_calc=prerequisites,
            )
        self.DeclareVectorOutputPort(
            "switch_positions",
            len(SWITCH_JOINTS),
            lambda context, output: output.SetFromVector(self._positions(context)[0]),
            prerequisites_of_calc={self._state_in.ticket()},
        )

    # -- configuration ---------------------------------------------------------------------

    @property
    def button_params(self) -> ButtonParams:
        return self._button

    @property
    def knob_params(self) -> KnobParams:
        return self._knob

    @property
    def estop_params(self) -> EStopParams:
        return self._estop

    def state_rows(self, joint_name: str) -> tuple[int, int]:
        """Rows of a switch joint's position and velocity in the `switch_box_state` vector."""
        i = SWITCH_JOINTS.index(joint_name)
        return int(self._iq[i]), int(self._iv[i])

    def generalized_force_row(self, joint_name: str) -> int:
        """Row of a switch joint in the `generalized_force` output (its plant velocity index)."""
        return int(self._v_full[SWITCH_JOINTS.index(joint_name)])

    def _check_limits(self, joints: list[Joint]) -> None:
        """The SDF's hard stops must be the configured ones, or the two would fight."""
        expected = (
            self._button.travel_m,
            self._button.travel_m,
            self._knob.throw_rad,
            self._estop.stroke_m,
            self._estop.twist_max_rad,
        )
        for joint, upper in zip(joints, expected, strict=True):
            lo = float(joint.position_lower_limits()[0])
            hi = float(joint.position_upper_limits()[0])
            _require(
                abs(lo) < 1e-9 and abs(hi - upper) < 1e-9,
                f"joint {joint.name()} has limits [{lo}, {hi}] but the switch configuration "
                f"expects [0, {upper}]",
            )

    def _check_damping(self, push: Joint) -> None:
        """A configured push damping must be the plant's (else the latched head can chatter)."""
        wanted = self._estop.push_damping_N_s_per_m
        if wanted is None:
            return
        have = float(push.default_damping_vector()[0])
        _require(
            abs(have - wanted) < 1e-9,
            f"joint {push.name()} has damping {have} N·s/m but the switch configuration expects "
            f"{wanted}: call apply_switch_damping before the plant is finalized",
        )

    def set_estop_latched(
        self,
        context: Context,
        latched: bool,
        plant: MultibodyPlant | None = None,
        plant_context: Context | None = None,
    ) -> None:
        """Set the latch state; with the plant and its context, also put the head where it rests
        (the latched depth, or 0) with zero velocity and no twist."""
        context.SetDiscreteState(
            self._latch_index, np.array([float(LATCHED if latched else UNLATCHED)])
        )
        if plant is not None and plant_context is not None:
            push = plant.GetJointByName(ESTOP_PUSH_JOINT, self._instance)
            twist = plant.GetJointByName(ESTOP_TWIST_JOINT, self._instance)
            push.set_translation(plant_context, self._estop.latched_depth_m if latched else 0.0)
            push.set_translation_rate(plant_context, 0.0)
            twist.set_angle(plant_context, 0.0)
            twist.set_angular_rate(plant_context, 0.0)

    # -- calculations ----------------------------------------------------------------------

    def _positions(self, context: Context) -> tuple[np.ndarray, np.ndarray]:
        x = self._state_in.Eval(context)
        return x[self._iq], x[self._iv]

    def _switch_q(self, context: Context) -> list[float]:
        """The five switch positions as floats (one Eval, one tolist)."""
        x = self._state_in.Eval(context).tolist()
        return [x[i] for i in self._rows_q]

    def _latch_state(self, context: Context) -> int:
        # The latch is the only discrete state: the one-group accessor is the cheapest read.
        return int(round(context.get_discrete_state_vector().GetAtIndex(0)))

    def _update_latch(self, context: Context, discrete_state: DiscreteValues) -> None:
        x = self._state_in.Eval(context).tolist()
        latch = self._latch_state(context)
        nxt = self._laws.latch_next(latch, x[self._rows_q[3]], x[self._rows_q[4]])
        # discrete_state starts as a copy of the current state: only a change needs writing.
        if nxt != latch:
            discrete_state.get_mutable_vector(self._latch_index).SetAtIndex(0, float(nxt))

    def _switch_state(self, context: Context) -> np.ndarray:
        q = self._switch_q(context)
        latch = self._latch_state(context)
        pressed = self._laws.button_pressed_depth_m
        return np.array(
            [
                float(q[0] >= pressed),
                float(q[1] >= pressed),
                float(1 if q[2] >= self._laws.knob_half_throw_rad else 0),
                float(latch == LATCHED),
                float(latch),
            ]
        )

    def _calc_switch_state(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._switch_state(context))

    def _calc_generalized_force(self, context: Context, output: BasicVector) -> None:
        q = self._switch_q(context)
        latch = self._latch_state(context)
        laws, rows, tau = self._laws, self._rows_v_full, self._tau
        # The resistance pushes back towards rest, i.e. against the joint's positive direction.
        tau[rows[0]] = -laws.button(q[0])
        tau[rows[1]] = -laws.button(q[1])
        tau[rows[2]] = -laws.knob(q[2])
        tau[rows[3]] = -laws.estop_push(q[3], latch)
        tau[rows[4]] = -laws.estop_twist(q[4])
        output.SetFromVector(tau)


def apply_switch_damping(
    plant: MultibodyPlant, switch_box_instance: ModelInstanceIndex, config: SwitchBoxConfig
) -> None:
    """Give the switch joints the damping the configuration asks for, where it differs from the
    model file's (the datasheet e-stop's push joint); call before `plant.Finalize()`."""
    damping = config.resolved_estop().push_damping_N_s_per_m
    if damping is not None:
        joint = plant.GetMutableJointByName(ESTOP_PUSH_JOINT, switch_box_instance)
        joint.set_default_damping(damping)  # type: ignore[attr-defined]


def add_switch_box_mechanics(
    builder: DiagramBuilder,
    plant: MultibodyPlant,
    switch_box_instance: ModelInstanceIndex,
    config: SwitchBoxConfig | None = None,
    connect_applied_force: bool = True,
) -> SwitchBoxMechanics:
    """Add SwitchBoxMechanics for a finalized plant and wire its state input; by default also
    wire its force output straight into the plant's `applied_generalized_force` input (pass
    `connect_applied_force=False` to sum it with other generalized forces yourself)."""
    mechanics = builder.AddNamedSystem(
        "switch_box_mechanics", SwitchBoxMechanics(plant, switch_box_instance, config)
    )
    builder.Connect(
        plant.get_state_output_port(switch_box_instance),
        mechanics.GetInputPort("switch_box_state"),
    )
    if connect_applied_force:
        builder.Connect(
            mechanics.GetOutputPort("generalized_force"),
            plant.get_applied_generalized_force_input_port(),
        )
    return mechanics
