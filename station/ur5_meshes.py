"""The UR5's shape in our model's link frames, for Meshcat and the replays.

Our UR5 (models/ur5/ur5.sdf) is built from the DH table with cylinders for its collision and
its look. Where the optional `visual` extra is installed (PyPI's example-robot-data, BSD, which
ships ROS-Industrial's ur_description), the arm is drawn with ur_description's UR5 link meshes
instead; the collision geometry, the inertias and so the physics stay ours. The meshes drawn are
ur_description's low-polygon ones (its collision STLs, handed to Meshcat as OBJ): its detailed
Collada visuals make the replays too heavy to open (docs/station.md).

The meshes' poses are read from ur_description's URDF, not copied: both models are posed at
q = 0 and each mesh is re-expressed in our link frame, with the URDF's `base` link (the UR
controller's base frame, as ours) as the common world. The two models share the controller's
joint zero and axes, so the pose of a mesh in our link frame is the same at every q
(tests/test_station.py checks it at random joint angles).
"""

from __future__ import annotations

import functools
import importlib.metadata
from pathlib import Path
from xml.etree import ElementTree

import numpy as np
from pydrake.common import MemoryFile
from pydrake.geometry import InMemoryMesh, Mesh, Role, SceneGraph
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex

#: Where example-robot-data keeps its models inside its installed files, and the UR5's URDF there.
SHARE = "cmeel.prefix/share/example-robot-data"
URDF = "robots/ur_description/urdf/ur5_robot.urdf"
#: How the URDF names its mesh files: package://example-robot-data/<path in SHARE>.
PACKAGE_PREFIX = "package://example-robot-data/"
#: ur_description's frame that is the UR controller's base frame (our model's `base_link`).
URDF_BASE = "base"
MESH_COLOR = [0.72, 0.74, 0.78, 1.0]


def share_dir() -> Path | None:
    """example-robot-data's model folder, or None if the `visual` extra is not installed."""
    try:
        distribution = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        return None
    path = Path(str(distribution.locate_file(SHARE)))
    return path if (path / URDF).is_file() else None


def ur_description_plant(
    share: Path,
) -> tuple[MultibodyPlant, ModelInstanceIndex, dict[str, tuple[RigidTransform, Path]]]:
    """ur_description's UR5 as a finalized model-only plant (its geometry dropped: Drake reads
    neither its STL collisions nor needs its visuals here), and each link's STL mesh with its
    pose in the link frame, from the URDF's collision elements."""
    root = ElementTree.parse(share / URDF).getroot()
    shapes = {}
    for link in root.iter("link"):
        for collision in link.findall("collision"):
            mesh = collision.find("geometry/mesh")
            if mesh is not None:
                path = share / mesh.get("filename", "").removeprefix(PACKAGE_PREFIX)
                shapes[link.get("name", "")] = (_origin(collision.find("origin")), path)
            link.remove(collision)
        for visual in link.findall("visual"):
            link.remove(visual)
    plant = MultibodyPlant(0.0)
    (model,) = Parser(plant).AddModelsFromString(
        ElementTree.tostring(root, encoding="unicode"), "urdf"
    )
    plant.Finalize()
    return plant, model, shapes


def _origin(element: ElementTree.Element | None) -> RigidTransform:
    if element is None:
        return RigidTransform()
    xyz = [float(v) for v in element.get("xyz", "0 0 0").split()]
    rpy = [float(v) for v in element.get("rpy", "0 0 0").split()]
    return RigidTransform(RollPitchYaw(rpy), xyz)


def stl_as_obj(path: Path) -> str:
    """A binary STL's triangles as OBJ text (three vertices a face, so that Meshcat shades each
    face flat, as the low-polygon mesh is meant to look)."""
    data = path.read_bytes()
    count = int.from_bytes(data[80:84], "little")
    record = np.dtype([("normal", "<f4", 3), ("vertices", "<f4", (3, 3)), ("attribute", "<u2")])
    triangles = np.frombuffer(data, dtype=record, count=count, offset=84)["vertices"]
    lines = [f"v {x:.6g} {y:.6g} {z:.6g}" for x, y, z in triangles.reshape(-1, 3)]
    lines += [f"f {3 * i + 1} {3 * i + 2} {3 * i + 3}" for i in range(count)]
    return "\n".join(lines) + "\n"


@functools.cache
def link_meshes(package_xml: str, ours_url: str) -> tuple[tuple[str, RigidTransform, str], ...]:
    """(our link, X_LinkMesh in our link's frame, mesh file) for each link of the arm; empty
    without the `visual` extra. `ours_url`: our UR5 model in the package of `package_xml`."""
    share = share_dir()
    if share is None:
        return ()
    theirs, model, shapes = ur_description_plant(share)
    ours = MultibodyPlant(0.0)
    parser = Parser(ours)
    parser.package_map().AddPackageXml(package_xml)
    (arm,) = parser.AddModels(url=ours_url)
    ours.WeldFrames(ours.world_frame(), ours.GetFrameByName("base", arm))
    ours.Finalize()
    their_context, our_context = theirs.CreateDefaultContext(), ours.CreateDefaultContext()
    X_WB = theirs.GetFrameByName(URDF_BASE, model).CalcPoseInWorld(their_context)
    meshes = []
    # ur_description names its links as ours (DH frames) are named.
    for link in [ours.get_body(i).name() for i in ours.GetBodyIndices(arm)]:
        X_LG, path = shapes[link]
        X_BL = X_WB.InvertAndCompose(
            theirs.GetBodyByName(link, model).body_frame().CalcPoseInWorld(their_context)
        )
        X_oursL = ours.GetBodyByName(link, arm).body_frame().CalcPoseInWorld(our_context)
        meshes.append((link, X_oursL.InvertAndCompose(X_BL) @ X_LG, str(path)))
    return tuple(meshes)


def draw_with_meshes(
    plant: MultibodyPlant,
    scene_graph: SceneGraph,
    ur5: ModelInstanceIndex,
    package_xml: str,
    ours_url: str,
) -> bool:
    """Before `plant` is finalized: the arm's own illustration (its cylinders) replaced by
    ur_description's link meshes; its collision geometry untouched. False (nothing changed)
    without the `visual` extra."""
    meshes = link_meshes(package_xml, ours_url)
    if not meshes:
        return False
    inspector = scene_graph.model_inspector()
    for link in {link for link, _, _ in meshes}:
        frame = plant.GetBodyFrameIdOrThrow(plant.GetBodyByName(link, ur5).index())
        for geometry in inspector.GetGeometries(frame, Role.kIllustration):
            scene_graph.RemoveRole(plant.get_source_id(), geometry, Role.kIllustration)
    for link, X_LG, path in meshes:
        obj = MemoryFile(_obj_text(path), ".obj", Path(path).stem)
        plant.RegisterVisualGeometry(
            plant.GetBodyByName(link, ur5), X_LG, Mesh(InMemoryMesh(mesh_file=obj)),
            f"ur5_{link}_mesh", MESH_COLOR,
        )  # fmt: skip
    return True


@functools.cache
def _obj_text(path: str) -> str:
    return stl_as_obj(Path(path))
