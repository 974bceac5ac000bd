"""Tests of the switch box: the force laws by hand, then each switch in a MultibodyPlant.

The plant tests use the real model file (package://ilc_admittance_models/switch_box/...), a
discrete plant at 1 ms with SAP and hydroelastic contact, and two kinds of test "hands":
- a probe: a compliant hydroelastic sphere on a prismatic joint, driven along the press axis by a
  PD-controlled actuator following a trajectory; the force it feels is its generalized contact
  force, compared with the force law at the cap's measured depth;
- a joint hand: a PD torque on a rotary switch joint (knob, e-stop twist), switched on and off by
  a schedule; its torque is compared with the torque law at the measured angle.
In both, the expected value adds the joint's SDF damping times the measured velocity.
"""

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from pydrake.common.yaml import yaml_load_typed
from pydrake.geometry import (
    AddCompliantHydroelasticProperties,
    AddContactMaterial,
    ProximityProperties,
    Sphere,
)
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import (
    AddMultibodyPlant,
    CoulombFriction,
    MultibodyPlant,
    MultibodyPlantConfig,
)
from pydrake.multibody.tree import (
    FixedOffsetFrame,
    ModelInstanceIndex,
    PdControllerGains,
    PrismaticJoint,
    SpatialInertia,
)
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, Context, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import Adder, LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from systems.switch_laws import (
    DATASHEET,
    LATCHED,
    PAPER,
    RELEASED,
    SWITCH_JOINTS,
    UNLATCHED,
    ButtonParams,
    EStopParams,
    KnobParams,
    SwitchBoxConfig,
    button_force,
    estop_latch_next,
    estop_preset,
    estop_push_force,
    estop_spring_force,
    estop_twist_torque,
    knob_position_index,
    knob_preset,
    knob_torque,
)
from systems.switches import SwitchBoxMechanics, add_switch_box_mechanics, apply_switch_damping

MODEL_URL = "package://ilc_admittance_models/switch_box/switch_box.sdf"
PACKAGE_XML = str(Path(__file__).resolve().parents[1] / "models" / "package.xml")
DEG = math.pi / 180.0
ESTOP_TWIST = "estop_twist"

#: The documented rest poses (box frame = world here): each moving body's origin, the centre of
#: its outer face. The station builder relies on these.
REST_ORIGINS = {
    "button_1": (0.085, 0.090, 0.0),
    "button_2": (0.085, 0.030, 0.0),
    "knob": (0.104, -0.030, 0.0),
    "estop_head": (0.110, -0.090, 0.0),
}


# ---------------------------------------------------------------------------------------------
# Force laws against hand-computed values
# ---------------------------------------------------------------------------------------------


def test_button_force_hand_values() -> None:
    p = ButtonParams()
    # Far from the dip it is preload + k q; the dip (0.4 N, w 0.15 mm) is e^-27 away at 1.5 mm.
    assert button_force(0.0, p) == pytest.approx(2.5, abs=1e-9)
    assert button_force(1.5e-3, p) == pytest.approx(3.25, abs=1e-9)
    assert button_force(2.6e-3, p) == pytest.approx(2.5 + 1.3 - 0.4, abs=1e-9)
    assert button_force(2.75e-3, p) == pytest.approx(3.875 - 0.4 * math.exp(-0.5), abs=1e-9)
    # End stops: 5 kN/m penalties beyond 0 and 4.3 mm.
    assert button_force(4.4e-3, p) == pytest.approx(2.5 + 2.2 + 0.5, abs=1e-9)
    assert button_force(-0.1e-3, p) == pytest.approx(2.5 - 0.05 - 0.5, abs=1e-9)
    # The tactile dip makes the profile non-monotonic around the NO point.
    q = np.linspace(2.0e-3, 3.2e-3, 241)
    f = button_force(q, p)
    assert np.min(np.diff(f)) < 0.0
    assert f[np.argmin(np.abs(q - 2.3e-3))] > f[np.argmin(np.abs(q - 2.6e-3))]


def test_knob_torque_hand_values() -> None:
    p = knob_preset(PAPER)
    hold = 0.2 * math.sin(2 * math.pi * 3 / 96)  # detent period 96° (90° + 2 x 3° over-travel)
    assert hold == pytest.approx(0.039018, abs=1e-6)
    assert knob_torque(0.0, p) == pytest.approx(hold, abs=1e-9)
    assert knob_torque(21 * DEG, p) == pytest.approx(0.2, abs=1e-9)  # the peak
    assert knob_torque(45 * DEG, p) == pytest.approx(0.0, abs=1e-9)  # over centre
    assert knob_torque(69 * DEG, p) == pytest.approx(-0.2, abs=1e-9)
    assert knob_torque(90 * DEG, p) == pytest.approx(-hold, abs=1e-9)
    assert knob_torque(95 * DEG, p) == pytest.approx(-hold + 2.0 * 5 * DEG, abs=1e-9)
    assert knob_torque(-2 * DEG, p) == pytest.approx(hold - 2.0 * 2 * DEG, abs=1e-9)
    assert knob_preset(DATASHEET).peak_torque_Nm == 0.14
    assert knob_torque(21 * DEG, knob_preset(DATASHEET)) == pytest.approx(0.14, abs=1e-9)
    # Without over-travel it is the plain τ_pk sin(2πθ/90°).
    plain = KnobParams(overtravel_rad=0.0)
    assert knob_torque(10 * DEG, plain) == pytest.approx(0.2 * math.sin(40 * DEG), abs=1e-9)
    assert knob_torque(0.0, plain) == pytest.approx(0.0, abs=1e-12)
    assert knob_position_index(44 * DEG, p) == 0
    assert knob_position_index(46 * DEG, p) == 1


def test_estop_force_laws_hand_values() -> None:
    paper = estop_preset(PAPER)
    k = (8.0 - 0.7) / 3.9e-3
    assert paper.stiffness_N_per_m == pytest.approx(k)
    assert paper.stiffness_N_per_m == pytest.approx(1871.79, abs=0.01)  # paper's ≈ 1831 N/m
    assert estop_spring_force(0.0, paper) == pytest.approx(0.7)
    assert estop_push_force(3.9e-3, UNLATCHED, paper) == pytest.approx(8.0)
    assert estop_push_force(3.9e-3, RELEASED, paper) == pytest.approx(8.0)
    # Latched: 0 at the latched depth (3.2 mm), a ramp to the full spring at the stroke (4.3 mm),
    # the 20 kN/m catch above it.
    assert estop_push_force(3.2e-3, LATCHED, paper) == pytest.approx(0.0, abs=1e-12)
    assert estop_push_force(3.9e-3, LATCHED, paper) == pytest.approx(8.0 * 0.7 / 1.1)
    assert estop_push_force(4.3e-3, LATCHED, paper) == pytest.approx(0.7 + k * 4.3e-3)
    assert estop_push_force(3.0e-3, LATCHED, paper) == pytest.approx(-4.0)
    assert estop_push_force(4.4e-3, UNLATCHED, paper) == pytest.approx(0.7 + k * 4.4e-3 + 2.0)
    kt = (0.05 - 0.01) / (35 * DEG)
    assert paper.twist_stiffness_Nm_per_rad == pytest.approx(kt)
    assert estop_twist_torque(0.0, paper) == pytest.approx(0.01)
    assert estop_twist_torque(20 * DEG, paper) == pytest.approx(0.01 + kt * 20 * DEG)
    assert estop_twist_torque(35 * DEG, paper) == pytest.approx(0.05)
    assert estop_twist_torque(46 * DEG, paper) == pytest.approx(0.01 + kt * 45 * DEG + 1 * DEG)

    data = estop_preset(DATASHEET)
    assert data.stiffness_N_per_m == pytest.approx(14.0 / 3.9e-3)
    assert estop_push_force(0.0, UNLATCHED, data) == pytest.approx(30.0)
    assert estop_push_force(3.9e-3, UNLATCHED, data) == pytest.approx(44.0)
    assert estop_twist_torque(35 * DEG, data) == pytest.approx(0.16)
    assert estop_twist_torque(0.0, data) == pytest.approx(0.08)


def test_estop_latch_state_machine_with_hysteresis() -> None:
    p = EStopParams()
    assert estop_latch_next(UNLATCHED, 3.89e-3, 0.0, p) == UNLATCHED
    assert estop_latch_next(UNLATCHED, 3.9e-3, 0.0, p) == LATCHED
    assert estop_latch_next(UNLATCHED, 4.0e-3, 40 * DEG, p) == UNLATCHED  # held twisted: no catch
    assert estop_latch_next(LATCHED, 0.0, 0.0, p) == LATCHED  # stays latched when let go
    assert estop_latch_next(LATCHED, 3.2e-3, 34.9 * DEG, p) == LATCHED
    assert estop_latch_next(LATCHED, 3.2e-3, 35.0 * DEG, p) == RELEASED
    # Released: no re-latching while the twist is above the re-arm angle (10°), even pressed.
    assert estop_latch_next(RELEASED, 4.0e-3, 20 * DEG, p) == RELEASED
    assert estop_latch_next(RELEASED, 1.0e-3, 9.9 * DEG, p) == UNLATCHED
    with pytest.raises(ValueError):
        estop_latch_next(7, 0.0, 0.0, p)


def test_config_presets_validation_and_yaml() -> None:
    assert SwitchBoxConfig().resolved_estop().latching_force_N == 8.0
    cfg = yaml_load_typed(schema=SwitchBoxConfig, data="preset: datasheet\n")
    assert cfg.resolved_estop().latching_force_N == 44.0
    assert cfg.resolved_estop().reset_torque_Nm == 0.16
    assert cfg.resolved_knob().peak_torque_Nm == 0.14
    custom = yaml_load_typed(
        schema=SwitchBoxConfig, data="preset: datasheet\nknob: {peak_torque_Nm: 0.3}\n"
    )
    assert custom.resolved_knob().peak_torque_Nm == 0.3
    with pytest.raises(ValueError, match="preset"):
        SwitchBoxConfig(preset="catalogue").validate()
    with pytest.raises(ValueError, match="latched_depth_m"):
        SwitchBoxConfig(estop=EStopParams(latched_depth_m=4.0e-3)).validate()


# ---------------------------------------------------------------------------------------------
# Test rigs in a MultibodyPlant
# ---------------------------------------------------------------------------------------------


@dataclass
class ProbeSpec:
    """A PD-driven compliant sphere pressing `device` along -x from `gap_m` in front of it."""

    device: str
    depth_knots: list[tuple[float, float]]  # (time s, probe advance m from its start)
    radius_m: float = 0.005
    modulus_Pa: float = 1.0e7
    gap_m: float = 0.5e-3


@dataclass
class HandSpec:
    """A PD torque on one switch joint; `segments` are (t0, t1, target0, target1 or None=off)."""

    joint: str
    segments: list[tuple[float, float, float, float | None]]
    kp: float = 2.0  # N·m/rad: explicit, so below 4 I / dt² of the light rotors
    kd: float = 0.004  # N·m·s/rad


class JointHand(LeafSystem):
    """Test hand: τ = kp (θ_d(t) - θ) - kd θ̇ on one switch joint while a segment is on."""

    def __init__(self, plant: MultibodyPlant, instance: ModelInstanceIndex, spec: HandSpec):
        super().__init__()
        self._spec = spec
        joint = plant.GetJointByName(spec.joint, instance)
        nq_i = plant.num_positions(instance)
        q_order = list(
            plant.GetPositionsFromArray(instance, np.arange(plant.num_positions(), dtype=float))
        )
        v_order = list(
            plant.GetVelocitiesFromArray(instance, np.arange(plant.num_velocities(), dtype=float))
        )
        self._iq = q_order.index(joint.position_start())
        self._iv = nq_i + v_order.index(joint.velocity_start())
        self._v_full = joint.velocity_start()
        self._nv = plant.num_velocities()
        self._state = self.DeclareVectorInputPort(
            "switch_box_state", nq_i + plant.num_velocities(instance)
        )
        deps = {self._state.ticket(), self.time_ticket()}
        self.DeclareVectorOutputPort("generalized_force", self._nv, self._calc_force, deps)
        self.DeclareVectorOutputPort("torque", 1, self._calc_torque, deps)

    def torque(self, context: Context) -> float:
        t = context.get_time()
        x = self._state.Eval(context)
        for t0, t1, a, b in self._spec.segments:
            if t0 <= t < t1:
                if b is None:
                    return 0.0
                target = a + (b - a) * (t - t0) / (t1 - t0)
                return self._spec.kp * (target - x[self._iq]) - self._spec.kd * x[self._iv]
        return 0.0

    def _calc_force(self, context: Context, output: BasicVector) -> None:
        tau = np.zeros(self._nv)
        tau[self._v_full] = self.torque(context)
        output.SetFromVector(tau)

    def _calc_torque(self, context: Context, output: BasicVector) -> None:
        output.SetAtIndex(0, self.torque(context))


@dataclass
class Rig:
    simulator: Simulator
    plant: MultibodyPlant
    instance: ModelInstanceIndex
    mechanics: SwitchBoxMechanics
    logs: dict = field(default_factory=dict)

    def log(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        log = self.logs[name].FindLog(self.simulator.get_context())
        return log.sample_times(), log.data()

    def damping(self, joint: str) -> float:
        return float(self.plant.GetJointByName(joint, self.instance).default_damping_vector()[0])


def build_rig(
    preset: str = PAPER,
    time_step: float = 1e-3,
    probe: ProbeSpec | None = None,
    hand: HandSpec | None = None,
) -> Rig:
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(
        MultibodyPlantConfig(
            time_step=time_step,
            discrete_contact_approximation="sap",
            contact_model="hydroelastic_with_fallback",
        ),
        builder,
    )
    parser = Parser(plant)
    parser.package_map().AddPackageXml(PACKAGE_XML)
    (instance,) = parser.AddModelsFromUrl(MODEL_URL)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("switch_box", instance))
    probe_instance = None
    if probe is not None:
        probe_instance = plant.AddModelInstance("probe")
        body = plant.AddRigidBody(
            "probe", probe_instance, SpatialInertia.SolidSphereWithMass(0.2, probe.radius_m)
        )
        x0, y0, z0 = REST_ORIGINS[probe.device]
        start = plant.AddFrame(
            FixedOffsetFrame(
                "probe_start",
                plant.world_frame(),
                RigidTransform([x0 + probe.gap_m + probe.radius_m, y0, z0]),
            )
        )
        slide = plant.AddJoint(PrismaticJoint("probe_slide", start, body.body_frame(), [-1, 0, 0]))
        motor = plant.AddJointActuator("probe_motor", slide)
        motor.set_controller_gains(PdControllerGains(p=1.0e5, d=300.0))
        props = ProximityProperties()
        AddCompliantHydroelasticProperties(probe.radius_m / 3, probe.modulus_Pa, props)
        AddContactMaterial(friction=CoulombFriction(0.5, 0.5), properties=props)
        plant.RegisterCollisionGeometry(
            body, RigidTransform(), Sphere(probe.radius_m), "tip", props
        )
    config = SwitchBoxConfig(preset=preset)
    apply_switch_damping(plant, instance, config)
    plant.Finalize()

    mechanics = add_switch_box_mechanics(
        builder, plant, instance, config, connect_applied_force=hand is None
    )
    logs = {
        "state": LogVectorOutput(plant.get_state_output_port(instance), builder, time_step),
        "switch": LogVectorOutput(mechanics.GetOutputPort("switch_state"), builder, time_step),
    }
    if probe is not None:
        times, depths = zip(*probe.depth_knots, strict=True)
        traj = PiecewisePolynomial.FirstOrderHold(list(times), np.array([depths]))
        source = builder.AddSystem(TrajectorySource(traj, output_derivative_order=1))
        builder.Connect(
            source.get_output_port(), plant.get_desired_state_input_port(probe_instance)
        )
        logs["probe_force"] = LogVectorOutput(
            plant.get_generalized_contact_forces_output_port(probe_instance), builder, time_step
        )
    if hand is not None:
        joint_hand = builder.AddSystem(JointHand(plant, instance, hand))
        builder.Connect(plant.get_state_output_port(instance), joint_hand.get_input_port(0))
        adder = builder.AddSystem(Adder(2, plant.num_velocities()))
        builder.Connect(mechanics.GetOutputPort("generalized_force"), adder.get_input_port(0))
        builder.Connect(joint_hand.GetOutputPort("generalized_force"), adder.get_input_port(1))
        builder.Connect(adder.get_output_port(), plant.get_applied_generalized_force_input_port())
        logs["hand"] = LogVectorOutput(joint_hand.GetOutputPort("torque"), builder, time_step)
    diagram = builder.Build()
    return Rig(Simulator(diagram), plant, instance, mechanics, logs)


def joint_slot(rig: Rig, joint: str) -> tuple[int, int]:
    """Rows of a joint's q and v in the logged instance state."""
    return rig.mechanics.state_rows(joint)


# ---------------------------------------------------------------------------------------------
# Plant tests
# ---------------------------------------------------------------------------------------------


def test_model_names_poses_and_passive_joints() -> None:
    rig = build_rig()
    plant, instance = rig.plant, rig.instance
    assert plant.num_actuators() == 0
    assert plant.num_positions(instance) == 5
    context = plant.CreateDefaultContext()
    for body, origin in REST_ORIGINS.items():
        pose = plant.GetFrameByName(body, instance).CalcPoseInWorld(context)
        np.testing.assert_allclose(pose.translation(), origin, atol=1e-12)
        np.testing.assert_allclose(pose.rotation().matrix(), np.eye(3), atol=1e-12)
    panel = plant.GetFrameByName("panel", instance).CalcPoseInWorld(context)
    np.testing.assert_allclose(panel.translation(), [0.080, 0.0, 0.0], atol=1e-12)
    for device, y in [("button_1", 0.09), ("button_2", 0.03), ("knob", -0.03), ("estop", -0.09)]:
        mount = plant.GetFrameByName(f"{device}_mount", instance).CalcPoseInWorld(context)
        np.testing.assert_allclose(mount.translation(), [0.080, y, 0.0], atol=1e-12)
    for name in SWITCH_JOINTS:
        joint = plant.GetJointByName(name, instance)
        axis = (
            joint.translation_axis() if joint.type_name() == "prismatic" else joint.revolute_axis()
        )
        np.testing.assert_allclose(axis, [-1.0, 0.0, 0.0])
    # A mechanics whose travel disagrees with the SDF's limits is refused.
    bad = SwitchBoxConfig(button=ButtonParams(travel_m=5e-3))
    with pytest.raises(ValueError, match="button_1_press"):
        SwitchBoxMechanics(plant, instance, bad)
    # The datasheet e-stop needs its own push damping in the plant (apply_switch_damping); a
    # plant without it is refused, and the paper plant keeps the file's damping.
    assert rig.damping("estop_push") == 8.0
    with pytest.raises(ValueError, match="estop_push has damping 8.0 .* expects 50.0"):
        SwitchBoxMechanics(plant, instance, SwitchBoxConfig(preset=DATASHEET))
    assert build_rig(DATASHEET).damping("estop_push") == 50.0


@pytest.mark.parametrize(
    "device,joint", [("button_1", "button_1_press"), ("button_2", "button_2_press")]
)
def test_button_press_curve_in_plant(device: str, joint: str) -> None:
    # Probe: 0.5 mm gap, then 5.3 mm in 1.3 s (≈ 4 mm/s) into the hard stop, then back out.
    knots = [(0.0, 0.0), (0.1, 0.0), (1.4, 5.3e-3), (2.2, 0.0), (2.4, 0.0)]
    rig = build_rig(probe=ProbeSpec(device, knots))
    rig.simulator.AdvanceTo(2.4)
    t, x = rig.log("state")
    _, f_probe = rig.log("probe_force")
    _, switch = rig.log("switch")
    iq, iv = joint_slot(rig, joint)
    q, v = x[iq], x[iv]
    force = -f_probe[0]  # the probe's joint axis is -x: the cap pushing back is negative there
    expected = button_force(q, rig.mechanics.button_params) + rig.damping(joint) * v
    sel = (t > 0.1) & (t < 1.4) & (q > 0.1e-3) & (q < 4.2e-3)
    error = np.abs(force[sel] - expected[sel])
    assert sel.sum() > 900
    assert error.max() < 0.05, error.max()
    # The curve really went through the dip and the pressed flag switched at 2.6 mm.
    k = 0 if device == "button_1" else 1
    pressed = switch[k] > 0.5
    assert np.all(pressed[q > 2.61e-3]) and not np.any(pressed[q < 2.59e-3])
    assert q.max() == pytest.approx(4.3e-3, abs=0.02e-3)  # the hard stop
    assert abs(q[-1]) < 2e-6 and not pressed[-1]  # momentary: back at rest when released
    # The other switches did not move.
    others = [rig.mechanics.state_rows(j)[0] for j in SWITCH_JOINTS if j != joint]
    assert np.abs(x[others]).max() < 1e-5


@pytest.mark.parametrize("preset", [PAPER, DATASHEET])
def test_estop_press_latch_twist_release_in_plant(preset: str) -> None:
    p = estop_preset(preset)
    # Probe presses 0.5 mm gap + 4.3 mm stroke + 0.7 mm into the stop over 1.2 s, backs off by
    # 1.5 s; the hand twists the head 0 -> 50° (it stops at 45°) from 1.8 s and lets go at 2.5 s.
    knots = [(0.0, 0.0), (0.1, 0.0), (1.3, 5.5e-3), (1.5, 0.0), (3.0, 0.0)]
    hand = HandSpec(ESTOP_TWIST, [(1.8, 2.3, 0.0, 50 * DEG), (2.3, 2.5, 50 * DEG, 50 * DEG)])
    rig = build_rig(preset, probe=ProbeSpec("estop_head", knots, modulus_Pa=5.0e7), hand=hand)
    rig.simulator.AdvanceTo(3.0)
    t, x = rig.log("state")
    _, f_probe = rig.log("probe_force")
    _, switch = rig.log("switch")
    _, hand_torque = rig.log("hand")
    iq, iv = joint_slot(rig, "estop_push")
    jq, jv = joint_slot(rig, ESTOP_TWIST)
    q, v, phi, omega = x[iq], x[iv], x[jq], x[jv]
    latch = np.round(switch[4]).astype(int)
    force = -f_probe[0]

    # Press curve up to the trigger: the return spring. (Past it the latch snaps: the resistance
    # drops and the head jumps ahead of the probe, a dynamic event the quasi-static law does not
    # describe; only the drop itself is checked.)
    expected = estop_push_force(q, UNLATCHED, p) + rig.damping("estop_push") * v
    sel = (t > 0.1) & (t < 1.3) & (q > 0.1e-3) & (latch == UNLATCHED)
    error = np.abs(force[sel] - expected[sel])
    tolerance = 0.05 + 0.005 * p.latching_force_N
    assert sel.sum() > 800
    assert error.max() < tolerance, (error.max(), tolerance)
    assert force[sel].max() == pytest.approx(p.latching_force_N, rel=0.01)
    first_latched = np.argmax(latch == LATCHED)
    after_snap = force[first_latched + 5 : first_latched + 20]
    assert after_snap.min() < 0.8 * p.latching_force_N

    # Latched exactly when the trigger depth was passed (a logged sample holds the latch state
    # computed from that same sample's q), and it stays down after the probe left.
    assert q[first_latched] >= p.trigger_depth_m
    assert np.all(q[:first_latched] < p.trigger_depth_m)
    held = (t > 1.6) & (t < 1.8)
    assert np.all(latch[held] == LATCHED) and np.all(switch[3][held] == 1.0)
    assert np.abs(q[held] - p.latched_depth_m).max() < 0.02e-3
    assert np.all(np.abs(force[held]) < 1e-9)  # the probe is off the head

    # Twist: the hand's torque follows the twist law; past the reset angle the latch lets go.
    ramp = (t > 1.85) & (t < 2.3) & (phi < 44 * DEG)
    expected_tau = estop_twist_torque(phi, p) + rig.damping(ESTOP_TWIST) * omega
    assert (
        np.abs(hand_torque[0][ramp] - expected_tau[ramp]).max() < 0.005 + 0.03 * p.reset_torque_Nm
    )
    first_released = np.argmax(latch == RELEASED)
    assert phi[first_released] >= p.reset_angle_rad
    assert np.all(phi[:first_released] < p.reset_angle_rad)
    # ...the head springs back up while still twisted, the twist springs back once let go, the
    # latch re-arms.
    assert q[(t > 2.4) & (t < 2.5)].max() < 0.01e-3
    assert abs(phi[-1]) < 0.5 * DEG and abs(q[-1]) < 0.01e-3
    assert latch[-1] == UNLATCHED and switch[3][-1] == 0.0


def test_knob_detent_curve_and_stay_put_in_plant() -> None:
    joint = "knob_turn"
    segments = [
        (0.0, 0.1, 0.0, 0.0),
        (0.1, 1.6, 0.0, 95 * DEG),  # turn slowly past 90°: measures the detent curve
        (1.6, 1.8, 95 * DEG, 90 * DEG),
        (1.8, 2.3, 0.0, None),  # let go at 90°
        (2.3, 2.6, 90 * DEG, 55 * DEG),  # back past the peak, not past centre (lags ~5°)...
        (2.6, 3.0, 0.0, None),  # ...let go: snaps back to 90°
        (3.0, 4.0, 90 * DEG, -5 * DEG),  # all the way back
        (4.0, 4.1, -5 * DEG, 0.0),
        (4.1, 4.6, 0.0, None),  # let go at 0°
    ]
    rig = build_rig(hand=HandSpec(joint, segments))
    rig.simulator.AdvanceTo(4.6)
    t, x = rig.log("state")
    _, switch = rig.log("switch")
    _, hand_torque = rig.log("hand")
    iq, iv = joint_slot(rig, joint)
    theta, omega = x[iq], x[iv]
    p = rig.mechanics.knob_params

    turning = ((t > 0.15) & (t < 1.6)) | ((t > 3.05) & (t < 4.0))
    turning &= (theta > 0.5 * DEG) & (theta < 89.5 * DEG)
    expected = knob_torque(theta, p) + rig.damping(joint) * omega
    error = np.abs(hand_torque[0][turning] - expected[turning])
    assert turning.sum() > 1000
    assert error.max() < 0.01, error.max()
    # Stays put in either position, and reports it.
    for t0, t1, angle, index in [(2.1, 2.3, 90, 1), (2.8, 3.0, 90, 1), (4.4, 4.6, 0, 0)]:
        window = (t > t0) & (t < t1)
        assert np.abs(theta[window] - angle * DEG).max() < 0.05 * DEG, (t0, angle)
        assert np.all(switch[2][window] == index)
    assert theta[(t > 2.3) & (t < 2.7)].min() < 65 * DEG  # it really went back to ~60°


#: The station's plant step (station/scenarios/*.yaml) must be among these: the springs are
#: explicit forces, so their stability depends on it.
STATION_TIME_STEP = 4e-3


@pytest.mark.parametrize(
    "preset,time_step",
    [(PAPER, 1e-3), (PAPER, 2e-3), (DATASHEET, 2e-3), (PAPER, STATION_TIME_STEP),
     (DATASHEET, STATION_TIME_STEP)],
)  # fmt: skip
def test_released_switches_settle_and_stay_stable(preset: str, time_step: float) -> None:
    rig = build_rig(preset, time_step)
    context = rig.simulator.get_mutable_context()
    plant_context = rig.plant.GetMyMutableContextFromRoot(context)
    mech_context = rig.mechanics.GetMyMutableContextFromRoot(context)
    p = rig.mechanics.estop_params
    # Start every switch away from rest, with some speed; the e-stop latched but pushed in.
    rig.mechanics.set_estop_latched(mech_context, True, rig.plant, plant_context)
    start = {
        "button_1_press": (2.0e-3, 0.05),
        "button_2_press": (4.0e-3, -0.05),
        "knob_turn": (30 * DEG, 2.0),
        "estop_push": (4.2e-3, 0.0),
        ESTOP_TWIST: (20 * DEG, -1.0),
    }
    rows = {name: rig.mechanics.state_rows(name) for name in SWITCH_JOINTS}
    x0 = np.zeros(10)
    for name, (iq, iv) in rows.items():
        x0[iq], x0[iv] = start[name]
    rig.plant.SetPositionsAndVelocities(plant_context, rig.instance, x0)
    rig.simulator.AdvanceTo(0.5)
    t, x = rig.log("state")
    _, switch = rig.log("switch")
    q_end = {name: x[iq, -1] for name, (iq, _) in rows.items()}
    v_tail = np.array([x[iv, t > 0.4] for _, iv in rows.values()])
    assert abs(q_end["button_1_press"]) < 5e-6 and abs(q_end["button_2_press"]) < 5e-6
    assert abs(q_end["knob_turn"]) < 0.05 * DEG and abs(q_end[ESTOP_TWIST]) < 0.05 * DEG
    assert q_end["estop_push"] == pytest.approx(p.latched_depth_m, abs=0.02e-3)
    assert np.abs(v_tail).max() < 1e-3
    assert switch[4][-1] == LATCHED
    assert np.all(np.isfinite(x))


def test_mechanics_ports_signs_and_latch_setter() -> None:
    rig = build_rig(DATASHEET)
    mech = rig.mechanics
    context = mech.CreateDefaultContext()
    depth = {
        "button_1_press": 3.0e-3,
        "button_2_press": 1.0e-3,
        "knob_turn": 60 * DEG,
        "estop_push": 2.0e-3,
        ESTOP_TWIST: 10 * DEG,
    }
    x = np.zeros(10)
    for name, value in depth.items():
        x[mech.state_rows(name)[0]] = value
    x[mech.state_rows("button_1_press")[1]] = 0.1  # velocities do not enter the force laws
    mech.GetInputPort("switch_box_state").FixValue(context, x)
    tau = mech.GetOutputPort("generalized_force").Eval(context)
    assert tau.shape == (rig.plant.num_velocities(),)
    laws = {
        "button_1_press": button_force(3.0e-3, mech.button_params),
        "button_2_press": button_force(1.0e-3, mech.button_params),
        "knob_turn": knob_torque(60 * DEG, mech.knob_params),
        "estop_push": estop_push_force(2.0e-3, UNLATCHED, mech.estop_params),
        ESTOP_TWIST: estop_twist_torque(10 * DEG, mech.estop_params),
    }
    for name, resistance in laws.items():
        assert tau[mech.generalized_force_row(name)] == pytest.approx(-resistance)
    assert tau[mech.generalized_force_row("knob_turn")] > 0.0  # past centre: snaps on to 90°
    np.testing.assert_allclose(
        mech.GetOutputPort("switch_state").Eval(context), [1.0, 0.0, 1.0, 0.0, UNLATCHED]
    )
    assert mech.GetOutputPort("button_1.pressed").Eval(context)[0] == 1.0
    assert mech.GetOutputPort("button_2.pressed").Eval(context)[0] == 0.0
    assert mech.GetOutputPort("knob.position_index").Eval(context)[0] == 1.0
    np.testing.assert_allclose(
        mech.GetOutputPort("switch_positions").Eval(context),
        [depth[name] for name in SWITCH_JOINTS],
    )
    mech.set_estop_latched(context, True)
    assert mech.GetOutputPort("estop.latched").Eval(context)[0] == 1.0
    latched_force = estop_push_force(2.0e-3, LATCHED, mech.estop_params)
    assert latched_force < 0.0  # above the latched depth the catch pulls the head back in
    assert tau[mech.generalized_force_row("estop_push")] != pytest.approx(-latched_force)
    tau = mech.GetOutputPort("generalized_force").Eval(context)
    assert tau[mech.generalized_force_row("estop_push")] == pytest.approx(-latched_force)
    # A box that starts latched (for the e-stop reset task).
    config = SwitchBoxConfig(preset=DATASHEET, estop_initially_latched=True)
    starts_latched = SwitchBoxMechanics(rig.plant, rig.instance, config)
    context = starts_latched.CreateDefaultContext()
    starts_latched.GetInputPort("switch_box_state").FixValue(context, x)
    assert starts_latched.GetOutputPort("estop.latched").Eval(context)[0] == 1.0
