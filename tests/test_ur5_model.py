"""System-level checks of the shipped UR5 and multi-tool models, loaded as Drake plants.

The oracles are independent of the model files: the DH forward kinematics and the potential
energy are re-implemented here in numpy from the published table (PHYSICAL_DATA.md), and the
tool's contact set-up is checked by actually computing hydroelastic contact surfaces.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from pydrake.geometry import (
    AddRigidHydroelasticProperties,
    Box,
    HydroelasticContactRepresentation,
    ProximityProperties,
    Role,
    SceneGraph,
)
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import (
    AddMultibodyPlantSceneGraph,
    CoulombFriction,
    MultibodyPlant,
)
from pydrake.multibody.tree import (
    CalcSpatialInertia,
    ModelInstanceIndex,
    SpatialInertia,
)
from pydrake.systems.framework import Context, Diagram, DiagramBuilder

PACKAGE_XML = Path(__file__).resolve().parents[1] / "models" / "package.xml"
UR5_URL = "package://ilc_admittance_models/ur5/ur5.sdf"
TOOL_URL = "package://ilc_admittance_models/tool/multi_tool.sdf"

# --- Independent oracle: the UR5 CB3 standard DH table and dynamics (PHYSICAL_DATA.md). ---
DH_A = np.array([0.0, -0.42500, -0.39225, 0.0, 0.0, 0.0])
DH_D = np.array([0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823])
DH_ALPHA = np.array([math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0])
LINK_MASSES = np.array([3.7, 8.393, 2.33, 1.219, 1.219, 0.1879])
LINK_COMS = np.array(  # in DH frame i
    [
        [0.0, -0.02561, 0.00193],
        [0.2125, 0.0, 0.11336],
        [0.15, 0.0, 0.0265],
        [0.0, -0.0018, 0.01634],
        [0.0, 0.0018, 0.01634],
        [0.0, 0.0, -0.001159],
    ]
)
JOINTS = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
LINKS = (
    "shoulder_link",
    "upper_arm_link",
    "forearm_link",
    "wrist_1_link",
    "wrist_2_link",
    "wrist_3_link",
)
EFFORTS = np.array([150.0, 150.0, 150.0, 28.0, 28.0, 28.0])
# The holding-torque oracle of PHYSICAL_DATA.md: dV/dq at q = 0 (g = 9.81 along -z of base).
DVDQ_AT_ZERO = np.array([0.0, -53.800, -15.642, 0.0, 0.0, 0.0])

TOOL_MASS = 0.25
FT_SENSOR_MASS = 0.1
FK_TOL = 1e-9

RANDOM_SEEDS = (1, 2, 3, 4, 5, 6)
CONFIG_IDS = [f"seed{seed}" for seed in RANDOM_SEEDS]


def dh_frames(q: np.ndarray) -> list[np.ndarray]:
    """Poses of DH frames 1..6 in frame 0: X_{i-1,i} = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)."""
    frames = []
    pose = np.eye(4)
    for qi, a, d, alpha in zip(q, DH_A, DH_D, DH_ALPHA, strict=True):
        ct, st, ca, sa = math.cos(qi), math.sin(qi), math.cos(alpha), math.sin(alpha)
        link = np.array(
            [
                [ct, -st * ca, st * sa, a * ct],
                [st, ct * ca, -ct * sa, a * st],
                [0.0, sa, ca, d],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
        pose = pose @ link
        frames.append(pose)
    return frames


def potential_energy(q: np.ndarray, g: float) -> float:
    """V(q) = sum_i m_i g z_i of the links' CoMs (the base does not move)."""
    energy = 0.0
    for pose, mass, com in zip(dh_frames(q), LINK_MASSES, LINK_COMS, strict=True):
        energy += mass * g * (pose @ np.append(com, 1.0))[2]
    return energy


def potential_gradient(q: np.ndarray, g: float, step: float = 1e-6) -> np.ndarray:
    grad = np.zeros(6)
    for j in range(6):
        dq = np.zeros(6)
        dq[j] = step
        grad[j] = (potential_energy(q + dq, g) - potential_energy(q - dq, g)) / (2.0 * step)
    return grad


def random_configurations() -> list[np.ndarray]:
    return [np.random.default_rng(seed).uniform(-math.pi, math.pi, 6) for seed in RANDOM_SEEDS]


# --- Plant construction. ---
@dataclass
class Station:
    diagram: Diagram
    plant: MultibodyPlant
    scene_graph: SceneGraph
    ur5: ModelInstanceIndex | None
    tool: ModelInstanceIndex | None
    context: Context

    @property
    def plant_context(self) -> Context:
        return self.plant.GetMyMutableContextFromRoot(self.context)


def make_parser(plant: MultibodyPlant) -> Parser:
    parser = Parser(plant)
    parser.package_map().AddPackageXml(str(PACKAGE_XML))
    return parser


def build(
    *,
    arm: bool = True,
    tool: bool = False,
    probes: tuple[tuple[str, Box, RigidTransform], ...] = (),
) -> Station:
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.001)
    parser = make_parser(plant)
    ur5 = tool_instance = None
    if arm:
        (ur5,) = parser.AddModels(url=UR5_URL)
        plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base", ur5))
    if tool:
        (tool_instance,) = parser.AddModels(url=TOOL_URL)
        if arm:
            plant.WeldFrames(
                plant.GetFrameByName("tool0", ur5),
                plant.GetFrameByName("ft_sensor", tool_instance),
                RigidTransform(),
            )
    for name, box, pose in probes:
        props = ProximityProperties()
        AddRigidHydroelasticProperties(props)
        props.AddProperty("material", "coulomb_friction", CoulombFriction(0.5, 0.5))
        plant.RegisterCollisionGeometry(plant.world_body(), pose, box, name, props)
    plant.Finalize()
    diagram = builder.Build()
    return Station(diagram, plant, scene_graph, ur5, tool_instance, diagram.CreateDefaultContext())


@pytest.fixture(scope="module")
def arm_station() -> Station:
    return build()


@pytest.fixture(scope="module")
def full_station() -> Station:
    return build(tool=True)


def set_q(station: Station, q: np.ndarray) -> Context:
    ctx = station.plant_context
    station.plant.SetPositions(ctx, station.ur5, q)
    station.plant.SetVelocities(ctx, station.ur5, np.zeros(6))
    return ctx


# --- UR5 kinematics. ---
def test_tool0_at_zero_is_the_published_check(arm_station: Station) -> None:
    ctx = set_q(arm_station, np.zeros(6))
    p = arm_station.plant.GetFrameByName("tool0", arm_station.ur5).CalcPoseInWorld(ctx)
    expected = np.array([DH_A[1] + DH_A[2], -(DH_D[3] + DH_D[5]), DH_D[0] - DH_D[4]])
    np.testing.assert_allclose(p.translation(), expected, rtol=0, atol=FK_TOL)
    np.testing.assert_allclose(p.translation(), [-0.81725, -0.19145, -0.00549], atol=2e-6)


def test_base_frame_is_the_world_welded_base_link(arm_station: Station) -> None:
    ctx = set_q(arm_station, np.zeros(6))
    plant = arm_station.plant
    for frame in ("base", "base_link"):
        pose = plant.GetFrameByName(frame, arm_station.ur5).CalcPoseInWorld(ctx)
        np.testing.assert_allclose(pose.GetAsMatrix4(), np.eye(4), atol=1e-15)


@pytest.mark.parametrize("q", [np.zeros(6), *random_configurations()], ids=["zero", *CONFIG_IDS])
def test_forward_kinematics_matches_dh(arm_station: Station, q: np.ndarray) -> None:
    ctx = set_q(arm_station, q)
    plant = arm_station.plant
    expected = dh_frames(q)
    tool0 = plant.GetFrameByName("tool0", arm_station.ur5).CalcPoseInWorld(ctx).GetAsMatrix4()
    np.testing.assert_allclose(tool0, expected[5], rtol=0, atol=FK_TOL)
    # Every link frame is its DH frame, so the CoMs in the table need no conversion.
    for link, pose in zip(LINKS, expected, strict=True):
        body = plant.GetBodyByName(link, arm_station.ur5)
        actual = plant.EvalBodyPoseInWorld(ctx, body).GetAsMatrix4()
        np.testing.assert_allclose(actual, pose, rtol=0, atol=FK_TOL)


# --- UR5 dynamics. ---
def test_gravity_points_down_base_z(arm_station: Station) -> None:
    np.testing.assert_allclose(
        arm_station.plant.gravity_field().gravity_vector(), [0.0, 0.0, -9.81], atol=0
    )


def test_gravity_torque_at_zero_is_the_holding_torque(arm_station: Station) -> None:
    ctx = set_q(arm_station, np.zeros(6))
    tau_g = arm_station.plant.CalcGravityGeneralizedForces(ctx)
    # Drake returns the generalized force *of* gravity, tau_g = -dV/dq.
    np.testing.assert_allclose(-tau_g, DVDQ_AT_ZERO, rtol=0, atol=1e-2)
    np.testing.assert_allclose(-tau_g, potential_gradient(np.zeros(6), 9.81), rtol=0, atol=1e-6)


@pytest.mark.parametrize("q", random_configurations(), ids=CONFIG_IDS)
def test_gravity_torque_is_the_potential_gradient(arm_station: Station, q: np.ndarray) -> None:
    ctx = set_q(arm_station, q)
    tau_g = arm_station.plant.CalcGravityGeneralizedForces(ctx)
    np.testing.assert_allclose(-tau_g, potential_gradient(q, 9.81), rtol=0, atol=1e-6)


def test_link_masses_and_coms_are_the_published_ones(arm_station: Station) -> None:
    plant = arm_station.plant
    for link, mass, com in zip(LINKS, LINK_MASSES, LINK_COMS, strict=True):
        body = plant.GetBodyByName(link, arm_station.ur5)
        assert body.default_mass() == pytest.approx(mass, abs=1e-12)
        np.testing.assert_allclose(body.default_com(), com, atol=1e-12)
        assert body.default_spatial_inertia().IsPhysicallyValid()
    base = plant.GetBodyByName("base_link", arm_station.ur5)
    assert base.default_mass() == pytest.approx(4.0)


def test_joints_and_limits(arm_station: Station) -> None:
    plant = arm_station.plant
    assert plant.num_positions() == 6 and plant.num_actuators() == 6
    for k, (name, effort) in enumerate(zip(JOINTS, EFFORTS, strict=True)):
        joint = plant.GetJointByName(name, arm_station.ur5)
        assert joint.type_name() == "revolute"
        assert joint.position_start() == k  # q order = UR controller joint order
        np.testing.assert_allclose(joint.position_lower_limits(), [-2 * math.pi], atol=1e-12)
        np.testing.assert_allclose(joint.position_upper_limits(), [2 * math.pi], atol=1e-12)
        np.testing.assert_allclose(joint.velocity_lower_limits(), [-math.pi], atol=1e-12)
        np.testing.assert_allclose(joint.velocity_upper_limits(), [math.pi], atol=1e-12)
        actuator = plant.GetJointActuatorByName(name, arm_station.ur5)
        assert actuator.joint().name() == name
        assert actuator.effort_limit() == pytest.approx(effort)


def test_arm_collision_geometry_is_light_and_not_hydroelastic(arm_station: Station) -> None:
    inspector = arm_station.scene_graph.model_inspector()
    plant = arm_station.plant
    count = 0
    for body_index in plant.GetBodyIndices(arm_station.ur5):
        frame_id = plant.GetBodyFrameIdOrThrow(body_index)
        for geometry in inspector.GetGeometries(frame_id, Role.kProximity):
            count += 1
            props = inspector.GetProximityProperties(geometry)
            assert not props.HasGroup("hydroelastic")
    assert 0 < count <= 6


# --- The multi-functional end-effector. ---
def test_tool_welds_onto_tool0(full_station: Station) -> None:
    plant = full_station.plant
    assert plant.num_positions() == 6  # nothing left floating
    q = random_configurations()[0]
    ctx = set_q(full_station, q)
    tool0 = plant.GetFrameByName("tool0", full_station.ur5).CalcPoseInWorld(ctx)
    sensor = plant.GetFrameByName("ft_sensor", full_station.tool).CalcPoseInWorld(ctx)
    ft_frame = plant.GetFrameByName("ft_frame", full_station.tool).CalcPoseInWorld(ctx)
    np.testing.assert_allclose(
        sensor.GetAsMatrix4(), tool0.GetAsMatrix4(), atol=1e-12
    )  # X_tool0_ftsensor = I
    X_tool0_ft = tool0.inverse() @ ft_frame
    np.testing.assert_allclose(
        X_tool0_ft.GetAsMatrix4(),
        RigidTransform([0.0, 0.0, 0.015]).GetAsMatrix4(),
        atol=1e-12,
    )


def test_ft_weld_reports_the_wrench_in_ft_frame(full_station: Station) -> None:
    plant = full_station.plant
    ctx = set_q(full_station, np.zeros(6))
    weld = plant.GetJointByName("ft_weld", full_station.tool)
    assert weld.type_name() == "weld"
    assert weld.parent_body().name() == "ft_sensor"
    assert weld.child_body().name() == "tool"
    # Reaction forces are expressed in the joint's child frame: make sure that is ft_frame.
    ft_frame = plant.GetFrameByName("ft_frame", full_station.tool)
    X = weld.frame_on_child().CalcPose(ctx, ft_frame)
    np.testing.assert_allclose(X.GetAsMatrix4(), np.eye(4), atol=1e-12)


def test_tool_masses(full_station: Station) -> None:
    plant = full_station.plant
    ctx = set_q(full_station, np.zeros(6))
    tool = plant.GetBodyByName("tool", full_station.tool)
    sensor = plant.GetBodyByName("ft_sensor", full_station.tool)
    assert tool.default_mass() == pytest.approx(TOOL_MASS)
    assert sensor.default_mass() == pytest.approx(FT_SENSOR_MASS)
    assert plant.CalcTotalMass(ctx, [full_station.tool]) == pytest.approx(0.35)
    assert tool.default_spatial_inertia().IsPhysicallyValid()


def test_tool_inertia_is_that_of_its_shapes(full_station: Station) -> None:
    """The SDF inertia equals uniform density over the (non-overlapping) visual shapes."""
    plant = full_station.plant
    inspector = full_station.scene_graph.model_inspector()
    tool = plant.GetBodyByName("tool", full_station.tool)
    frame_id = plant.GetBodyFrameIdOrThrow(tool.index())
    total = SpatialInertia.Zero()
    for geometry in inspector.GetGeometries(frame_id, Role.kIllustration):
        pose = inspector.GetPoseInFrame(geometry)
        part = CalcSpatialInertia(inspector.GetShape(geometry), 1.0)
        total += part.ReExpress(pose.rotation()).Shift(-pose.translation())
    scaled = SpatialInertia(TOOL_MASS, total.get_com(), total.get_unit_inertia())
    model = tool.default_spatial_inertia()
    np.testing.assert_allclose(model.get_com(), scaled.get_com(), atol=1e-7)
    np.testing.assert_allclose(
        model.CalcRotationalInertia().CopyToFullMatrix3(),
        scaled.CalcRotationalInertia().CopyToFullMatrix3(),
        atol=1e-9,
    )


TIP_POSES = {  # in the tool frame (= ft_frame): position, press axis (+z of the tip frame)
    "push_tip": ((0.110, 0.0, 0.014), (1.0, 0.0, 0.0)),
    "knob_tip": ((-0.112, 0.0, 0.014), (-1.0, 0.0, 0.0)),
    "cap_tip": ((0.0, 0.0, 0.064), (0.0, 0.0, 1.0)),
}


def test_tip_frames(full_station: Station) -> None:
    plant = full_station.plant
    ctx = set_q(full_station, np.zeros(6))
    tool_frame = plant.GetBodyByName("tool", full_station.tool).body_frame()
    axes = []
    for name, (position, axis) in TIP_POSES.items():
        X = plant.GetFrameByName(name, full_station.tool).CalcPose(ctx, tool_frame)
        np.testing.assert_allclose(X.translation(), position, atol=1e-12)
        z = X.rotation().matrix()[:, 2]
        np.testing.assert_allclose(z, axis, atol=1e-12)
        axes.append(z)
    # The knob slot's long direction (knob_tip +x) is the tool's z axis.
    X = plant.GetFrameByName("knob_tip", full_station.tool).CalcPose(ctx, tool_frame)
    np.testing.assert_allclose(X.rotation().matrix()[:, 0], [0.0, 0.0, 1.0], atol=1e-12)
    # Three ends, three different directions.
    for i in range(3):
        for j in range(i + 1, 3):
            assert np.dot(axes[i], axes[j]) <= 1e-12


def tool_proximity(station: Station) -> dict[str, ProximityProperties]:
    plant = station.plant
    inspector = station.scene_graph.model_inspector()
    found = {}
    for body_name in ("tool", "ft_sensor"):
        body = plant.GetBodyByName(body_name, station.tool)
        frame_id = plant.GetBodyFrameIdOrThrow(body.index())
        for geometry in inspector.GetGeometries(frame_id, Role.kProximity):
            assert body_name == "tool", "the sensor has no collision geometry"
            name = inspector.GetName(geometry).split("::")[-1]
            found[name] = inspector.GetProximityProperties(geometry)
    return found


def test_tool_ends_are_compliant_hydroelastic(full_station: Station) -> None:
    found = tool_proximity(full_station)
    for end in ("push_end", "knob_end", "cap_end"):
        assert any(name.startswith(end) for name in found), end
    for name, props in found.items():
        assert name.split("_")[0] in ("push", "knob", "cap"), name
        assert props.HasProperty("hydroelastic", "compliance_type"), name
        modulus = props.GetProperty("hydroelastic", "hydroelastic_modulus")
        assert 1e6 <= modulus <= 5e6, name
        assert props.HasProperty("hydroelastic", "resolution_hint"), name
        assert props.GetProperty("material", "hunt_crossley_dissipation") > 0.0, name
        friction = props.GetProperty("material", "coulomb_friction")
        assert friction.dynamic_friction() == pytest.approx(0.5), name


def test_tool_stays_clear_of_the_wrist(full_station: Station) -> None:
    """No wrist pose makes the tool penetrate wrist_1/wrist_2 (wrist_3 is welded to it, hence
    filtered). The forearm and the upper links can reach it in folded poses, as on the real arm."""
    plant = full_station.plant
    inspector = full_station.scene_graph.model_inspector()
    rng = np.random.default_rng(7)
    wrists = ("ur5::wrist_1_link", "ur5::wrist_2_link")
    for _ in range(200):
        q = np.concatenate([[0.0, -1.2, 1.5], rng.uniform(-math.pi, math.pi, 3)])
        ctx = set_q(full_station, q)
        query = plant.get_geometry_query_input_port().Eval(ctx)
        for pair in query.ComputePointPairPenetration():
            names = {inspector.GetName(pair.id_A), inspector.GetName(pair.id_B)}
            tool_hit = any(n.startswith("multi_tool::") for n in names)
            wrist_hit = any(n.startswith(wrists) for n in names)
            assert not (tool_hit and wrist_hit), (q, names)


# Probes: rigid hydroelastic boxes standing in for the switch parts, each occupying
# z >= 0 of its own face frame (the press goes along +z), far apart from one another.
PUSH_FACE = RigidTransform([0.0, 0.0, 0.0])
CAP_FACE = RigidTransform([1.0, 0.0, 0.0])
KNOB_FACE = RigidTransform([2.0, 0.0, 0.0])
KNOB_BAR = (0.030, 0.008, 0.020)  # long along x of the face frame, 8 mm wide, 20 mm deep
PENETRATION = 0.0005
SLOT_DEPTH = 0.014


def probe(face: RigidTransform, size: tuple[float, float, float]) -> tuple[Box, RigidTransform]:
    return Box(*size), face @ RigidTransform([0.0, 0.0, size[2] / 2])


@pytest.fixture(scope="module")
def probe_station() -> Station:
    probes = (
        ("push_probe", *probe(PUSH_FACE, (0.02, 0.02, 0.01))),
        ("cap_probe", *probe(CAP_FACE, (0.044, 0.044, 0.01))),
        ("knob_probe", *probe(KNOB_FACE, KNOB_BAR)),
    )
    return build(arm=False, tool=True, probes=probes)


def touching_tool_geometries(station: Station, tip: str, X_W_tip: RigidTransform) -> set[str]:
    """Place the free tool so that frame `tip` is at X_W_tip; return the tool parts in contact."""
    plant = station.plant
    ctx = station.plant_context
    sensor = plant.GetBodyByName("ft_sensor", station.tool)
    X_tip_sensor = plant.GetFrameByName(tip, station.tool).CalcPose(ctx, sensor.body_frame())
    plant.SetFreeBodyPose(ctx, sensor, X_W_tip @ X_tip_sensor.inverse())
    query = plant.get_geometry_query_input_port().Eval(ctx)
    inspector = station.scene_graph.model_inspector()
    touching = set()
    for surface in query.ComputeContactSurfaces(HydroelasticContactRepresentation.kPolygon):
        assert surface.total_area() > 0.0
        for geometry in (surface.id_M(), surface.id_N()):
            name = inspector.GetName(geometry)
            if name.startswith("multi_tool::"):
                touching.add(name.split("::")[-1])
    return touching


def test_push_end_makes_hydroelastic_contact(probe_station: Station) -> None:
    X = PUSH_FACE @ RigidTransform([0.0, 0.0, PENETRATION])
    assert touching_tool_geometries(probe_station, "push_tip", X) == {"push_end_tip"}


def test_cap_rim_rests_on_the_head(probe_station: Station) -> None:
    X = CAP_FACE @ RigidTransform([0.0, 0.0, PENETRATION])
    touching = touching_tool_geometries(probe_station, "cap_tip", X)
    assert touching == {f"cap_end_pad_{k}" for k in range(4)}


def test_knob_fork_takes_the_bar_and_twists_it(probe_station: Station) -> None:
    # Bar seated on the slot floor, aligned with the slot: only the floor touches.
    seated = KNOB_FACE @ RigidTransform([0.0, 0.0, SLOT_DEPTH + PENETRATION])
    assert touching_tool_geometries(probe_station, "knob_tip", seated) == {"knob_end_floor"}
    # Twisted about the press axis by 20 deg: both prongs bear on the bar's sides.
    twisted = seated @ RigidTransform(RotationMatrix(RollPitchYaw(0.0, 0.0, math.radians(20))))
    assert touching_tool_geometries(probe_station, "knob_tip", twisted) == {
        "knob_end_floor",
        "knob_end_prong_left",
        "knob_end_prong_right",
    }


def pressure_force(station: Station, tip: str, X_W_tip: RigidTransform) -> float:
    """Integral of the hydroelastic pressure over the contact surfaces, tool placed at X_W_tip."""
    touching_tool_geometries(station, tip, X_W_tip)  # places the tool
    query = station.plant.get_geometry_query_input_port().Eval(station.plant_context)
    force = 0.0
    for surface in query.ComputeContactSurfaces(HydroelasticContactRepresentation.kPolygon):
        mesh, pressure = surface.poly_mesh_W(), surface.poly_e_MN()
        for face in range(mesh.num_faces()):
            force += mesh.area(face) * pressure.EvaluateCartesian(face, mesh.element_centroid(face))
    return force


@pytest.mark.parametrize(
    ("tip", "face", "depth", "minimum"),
    [
        ("push_tip", PUSH_FACE, 0.0, 4.0),  # a momentary button needs ~3.8 N
        ("cap_tip", CAP_FACE, 0.0, 10.0),  # the "paper" e-stop preset needs ~8 N
        ("knob_tip", KNOB_FACE, SLOT_DEPTH, 10.0),
    ],
)
def test_tool_ends_are_stiff_enough(
    probe_station: Station, tip: str, face: RigidTransform, depth: float, minimum: float
) -> None:
    """The ends give less than 1 mm under the switches' operating forces."""
    force = pressure_force(probe_station, tip, face @ RigidTransform([0.0, 0.0, depth + 0.001]))
    assert minimum <= force <= 500.0
