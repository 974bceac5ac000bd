"""The switch box's force laws, as plain functions of a switch's position, and their parameters.

The model file `models/switch_box/switch_box.sdf` carries only bodies, joints, limits, damping
and contact geometry. Everything a switch *feels like* lives here: the push buttons' preloaded
spring with its tactile dip, the selector knob's over-centre detent, and the emergency stop's
spring, latch and twist-to-release. `SwitchBoxMechanics` (switches.py) applies them in the
MultibodyPlant; the reduced model tabulates them.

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


def require(ok: bool, what: str) -> None:
    """ValueError(what) unless ok: the switch configuration's checks."""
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
        require(self.travel_m > 0.0, f"button.travel_m must be > 0, got {self.travel_m}")
        require(self.preload_N >= 0.0, f"button.preload_N must be >= 0, got {self.preload_N}")
        require(self.stiffness_N_per_m >= 0.0, "button.stiffness_N_per_m must be >= 0")
        require(self.dip_width_m > 0.0, "button.dip_width_m must be > 0")
        require(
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
        require(self.throw_rad > 0.0, "knob.throw_rad must be > 0")
        require(self.peak_torque_Nm >= 0.0, "knob.peak_torque_Nm must be >= 0")
        require(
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
        require(
            0.0 < self.latched_depth_m < self.trigger_depth_m < self.stroke_m,
            "estop depths must satisfy 0 < latched_depth_m < trigger_depth_m < stroke_m, got "
            f"{self.latched_depth_m}, {self.trigger_depth_m}, {self.stroke_m}",
        )
        require(
            0.0 <= self.preload_N <= self.latching_force_N,
            "estop forces must satisfy 0 <= preload_N <= latching_force_N",
        )
        require(
            0.0 < self.rearm_angle_rad < self.reset_angle_rad < self.twist_max_rad,
            "estop angles must satisfy 0 < rearm_angle_rad < reset_angle_rad < twist_max_rad",
        )
        require(
            0.0 <= self.twist_preload_Nm <= self.reset_torque_Nm,
            "estop torques must satisfy 0 <= twist_preload_Nm <= reset_torque_Nm",
        )
        require(
            self.push_damping_N_s_per_m is None or self.push_damping_N_s_per_m > 0.0,
            f"estop.push_damping_N_s_per_m must be > 0 or null, got {self.push_damping_N_s_per_m}",
        )


def knob_preset(preset: str) -> KnobParams:
    """The knob of a preset: τ_pk 0.20 N·m ("paper", Table II ratio) or 0.14 N·m (XB4BD21)."""
    require(preset in PRESETS, f"preset must be one of {PRESETS}, got {preset!r}")
    return KnobParams(peak_torque_Nm=0.20 if preset == PAPER else 0.14)


def estop_preset(preset: str) -> EStopParams:
    """The e-stop of a preset.

    "paper": a low-force type (IDEC-like) matching the paper's ≈ 1831 N/m: 8 N at the trigger,
    0.05 N·m reset torque. "datasheet": XB4BS8445's 44 N latching force, with IDEC's 0.16 N·m
    reset torque and a high preload (30 N, assumed) as snap-action heads have. Its latched law
    is stiff (the catch's give: 41.5 N over 1.1 mm, 37.7 kN/m), which the file's push damping
    does not hold at the station's 4 ms plant step (a free latched head cycles numerically;
    docs/station.md). An explicit spring k with implicit damping c on a mass m is stable for
    k dt² < 4 m + 2 c dt; with the head and stem's 0.06 kg that asks for c > 45 N·s/m, so 50
    (1-2 % of the push force at 10 mm/s).
    """
    require(preset in PRESETS, f"preset must be one of {PRESETS}, got {preset!r}")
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
        require(self.preset in PRESETS, f"preset must be one of {PRESETS}, got {self.preset!r}")
        require(self.latch_update_period_s > 0.0, "latch_update_period_s must be > 0")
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
# more than the arithmetic; these evaluate the same expressions, in the same order, with floats
# and the math module. `SwitchLaws` holds each law's constants, read once from the parameters.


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
