"""Generate `ur5.sdf`, the UR5 (CB3) model, from the published standard DH table.

Run once (``python models/ur5/generate_ur5_sdf.py``) and commit the output next to this script;
nothing imports this module at run time. Every number comes from
`shared/design/PHYSICAL_DATA.md` (UR's "DH Parameters for calculations of kinematics and
dynamics" article); the inertia tensors and the visual/collision shapes are our own solid-cylinder
approximations, because UR publishes no inertia tensors.

Construction: the frame of link i *is* DH frame i (frame 0 is the UR controller's base frame).
Link i is posed in link i-1 at its theta_i = 0 DH transform Tz(d_i) Tx(a_i) Rx(alpha_i), and joint i
sits at the origin of link i-1 rotating about its z axis. Then the plant's forward kinematics is
Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i) chained, i.e. the DH forward kinematics, with q = 0 equal to
the UR controller's zero.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

# Standard DH table of the UR5 CB3 (a [m], d [m], alpha [rad]); theta offsets are all 0.
DH_A = (0.0, -0.42500, -0.39225, 0.0, 0.0, 0.0)
DH_D = (0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823)
DH_ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)

JOINT_NAMES = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
LINK_NAMES = (
    "base_link",
    "shoulder_link",
    "upper_arm_link",
    "forearm_link",
    "wrist_1_link",
    "wrist_2_link",
    "wrist_3_link",
)
# Joints 1-3 are the large drives, 4-6 the wrist drives (UR5 CB3 manual).
EFFORT_LIMITS = (150.0, 150.0, 150.0, 28.0, 28.0, 28.0)
VELOCITY_LIMIT = math.pi
POSITION_LIMIT = 2.0 * math.pi

BASE_MASS = 4.0


@dataclass(frozen=True)
class Cylinder:
    """A solid cylinder in a link frame: used for the inertia approximation and the shapes."""

    radius: float
    length: float
    axis: str  # "x", "y" or "z" of the link frame
    center: tuple[float, float, float]


@dataclass(frozen=True)
class LinkData:
    mass: float
    com: tuple[float, float, float]  # in the link (DH) frame
    # The cylinder whose inertia (about the CoM) stands for the link's.
    inertia_cylinder: Cylinder
    visuals: tuple[Cylinder, ...]
    collisions: tuple[Cylinder, ...]


def _cyl(radius: float, length: float, axis: str, center: tuple[float, float, float]) -> Cylinder:
    return Cylinder(radius, length, axis, center)


# Shapes, in each link's DH frame. Offsets along joint axes follow the UR5 layout: the upper arm
# lies ~0.136 m along the shoulder_lift axis from the pan axis, the forearm ~0.016 m (the DH table
# folds these into d4 = 0.13585 - 0.1197 + 0.093). Sizes are rounded outer dimensions of the arm.
_Z_UPPER_ARM = 0.13585
_Z_FOREARM = 0.13585 - 0.1197

LINKS: tuple[LinkData, ...] = (
    # base: a squat cylinder standing on the mounting face (frame 0 is that face's centre).
    LinkData(
        mass=BASE_MASS,
        com=(0.0, 0.0, 0.025),
        inertia_cylinder=_cyl(0.075, 0.05, "z", (0.0, 0.0, 0.025)),
        visuals=(_cyl(0.075, 0.05, "z", (0.0, 0.0, 0.025)),),
        collisions=(),
    ),
    # shoulder (frame 1 at the shoulder_lift axis, y1 = up at q = 0, z1 = shoulder_lift axis).
    LinkData(
        mass=3.7,
        com=(0.0, -0.02561, 0.00193),
        inertia_cylinder=_cyl(0.06, 0.15, "y", (0.0, -0.02561, 0.00193)),
        visuals=(
            _cyl(0.06, 0.13, "y", (0.0, -0.01, 0.0)),
            _cyl(0.06, 0.12, "z", (0.0, 0.0, 0.04)),
        ),
        collisions=(),
    ),
    # upper arm (frame 2 at the elbow axis, x2 pointing back to the shoulder).
    LinkData(
        mass=8.393,
        com=(0.2125, 0.0, 0.11336),
        inertia_cylinder=_cyl(0.055, 0.425, "x", (0.2125, 0.0, 0.11336)),
        visuals=(
            _cyl(0.045, 0.425, "x", (0.2125, 0.0, _Z_UPPER_ARM)),
            _cyl(0.06, 0.10, "z", (0.425, 0.0, _Z_UPPER_ARM)),
            _cyl(0.05, 0.14, "z", (0.0, 0.0, 0.09)),
        ),
        collisions=(),
    ),
    # forearm (frame 3 at the wrist_1 axis, x3 pointing back to the elbow).
    LinkData(
        mass=2.33,
        com=(0.15, 0.0, 0.0265),
        inertia_cylinder=_cyl(0.04, 0.39225, "x", (0.15, 0.0, 0.0265)),
        visuals=(
            _cyl(0.038, 0.39225, "x", (0.196125, 0.0, _Z_FOREARM)),
            _cyl(0.045, 0.10, "z", (0.0, 0.0, 0.055)),
        ),
        collisions=(_cyl(0.038, 0.36, "x", (0.196125, 0.0, _Z_FOREARM)),),
    ),
    # wrist 1 (frame 4 where the wrist_1 and wrist_2 axes cross; z4 = wrist_2 axis).
    LinkData(
        mass=1.219,
        com=(0.0, -0.0018, 0.01634),
        inertia_cylinder=_cyl(0.045, 0.11, "z", (0.0, -0.0018, 0.01634)),
        visuals=(
            _cyl(0.045, 0.09, "y", (0.0, 0.0, 0.0)),
            _cyl(0.045, 0.09, "z", (0.0, 0.0, 0.03)),
        ),
        collisions=(_cyl(0.045, 0.09, "z", (0.0, 0.0, 0.03)),),
    ),
    # wrist 2 (frame 5 on the wrist_3 axis, d6 behind the flange; z5 = wrist_3 axis). It stays
    # behind z5 = 0.07 so nothing of the arm sticks out in front of the flange.
    LinkData(
        mass=1.219,
        com=(0.0, 0.0018, 0.01634),
        inertia_cylinder=_cyl(0.045, 0.11, "z", (0.0, 0.0018, 0.01634)),
        visuals=(_cyl(0.045, 0.11, "z", (0.0, 0.0, 0.015)),),
        collisions=(_cyl(0.045, 0.11, "z", (0.0, 0.0, 0.015)),),
    ),
    # wrist 3 (frame 6 = the flange, tool0; z6 points out of the flange).
    LinkData(
        mass=0.1879,
        com=(0.0, 0.0, -0.001159),
        inertia_cylinder=_cyl(0.0375, 0.0254, "z", (0.0, 0.0, -0.001159)),
        visuals=(_cyl(0.0375, 0.012, "z", (0.0, 0.0, -0.006)),),
        collisions=(_cyl(0.0375, 0.012, "z", (0.0, 0.0, -0.006)),),
    ),
)

# Orientation (roll pitch yaw) that turns a cylinder's own z axis onto the link axis named.
_AXIS_RPY = {"x": (0.0, math.pi / 2, 0.0), "y": (math.pi / 2, 0.0, 0.0), "z": (0.0, 0.0, 0.0)}


def cylinder_inertia(cyl: Cylinder, mass: float) -> np.ndarray:
    """Rotational inertia of a solid cylinder about its centroid, in the link frame."""
    axial = 0.5 * mass * cyl.radius**2
    transverse = mass * (3.0 * cyl.radius**2 + cyl.length**2) / 12.0
    diagonal = {axis: transverse for axis in "xyz"}
    diagonal[cyl.axis] = axial
    return np.diag([diagonal["x"], diagonal["y"], diagonal["z"]])


def _fmt(value: float) -> str:
    # repr() is the shortest text that round-trips the double exactly (the FK test wants 1e-9 m).
    text = repr(float(value))
    if text.endswith(".0"):
        text = text[:-2]
    return "0" if text in ("0", "-0") else text


def _pose(xyz: tuple[float, float, float], rpy: tuple[float, float, float]) -> str:
    return " ".join(_fmt(v) for v in (*xyz, *rpy))


def _geometry_xml(cyl: Cylinder, name: str, kind: str, indent: str) -> str:
    rgba = "0.7 0.7 0.72 1" if kind == "visual" else ""
    material = (
        f"{indent}  <material><diffuse>{rgba}</diffuse></material>\n" if kind == "visual" else ""
    )
    return (
        f'{indent}<{kind} name="{name}">\n'
        f"{indent}  <pose>{_pose(cyl.center, _AXIS_RPY[cyl.axis])}</pose>\n"
        f"{indent}  <geometry><cylinder><radius>{_fmt(cyl.radius)}</radius>"
        f"<length>{_fmt(cyl.length)}</length></cylinder></geometry>\n"
        f"{material}"
        f"{indent}</{kind}>\n"
    )


def _link_xml(index: int) -> str:
    name = LINK_NAMES[index]
    data = LINKS[index]
    inertia = cylinder_inertia(data.inertia_cylinder, data.mass)
    if index == 0:
        pose = f"    <pose>{_pose((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))}</pose>\n"
    else:
        i = index - 1
        pose = (
            f'    <pose relative_to="{LINK_NAMES[index - 1]}">'
            f"{_pose((DH_A[i], 0.0, DH_D[i]), (DH_ALPHA[i], 0.0, 0.0))}</pose>\n"
        )
    out = f'  <link name="{name}">\n{pose}'
    out += (
        "    <inertial>\n"
        f"      <pose>{_pose(data.com, (0.0, 0.0, 0.0))}</pose>\n"
        f"      <mass>{_fmt(data.mass)}</mass>\n"
        "      <inertia>"
        f"<ixx>{_fmt(inertia[0, 0])}</ixx><ixy>0</ixy><ixz>0</ixz>"
        f"<iyy>{_fmt(inertia[1, 1])}</iyy><iyz>0</iyz><izz>{_fmt(inertia[2, 2])}</izz>"
        "</inertia>\n"
        "    </inertial>\n"
    )
    for k, cyl in enumerate(data.visuals):
        out += _geometry_xml(cyl, f"{name}_visual_{k}", "visual", "    ")
    for k, cyl in enumerate(data.collisions):
        out += _geometry_xml(cyl, f"{name}_collision_{k}", "collision", "    ")
    return out + "  </link>\n"


def _joint_xml(index: int) -> str:
    # Joint i+1 turns link i+1 about z of link i (DH frame i), at that frame's origin.
    parent, child = LINK_NAMES[index], LINK_NAMES[index + 1]
    return (
        f'  <joint name="{JOINT_NAMES[index]}" type="revolute">\n'
        f"    <parent>{parent}</parent>\n"
        f"    <child>{child}</child>\n"
        f'    <pose relative_to="{parent}">0 0 0 0 0 0</pose>\n'
        "    <axis>\n"
        "      <xyz>0 0 1</xyz>\n"
        "      <limit>\n"
        f"        <lower>{_fmt(-POSITION_LIMIT)}</lower>\n"
        f"        <upper>{_fmt(POSITION_LIMIT)}</upper>\n"
        f"        <effort>{_fmt(EFFORT_LIMITS[index])}</effort>\n"
        f"        <velocity>{_fmt(VELOCITY_LIMIT)}</velocity>\n"
        "      </limit>\n"
        "      <dynamics><damping>0</damping></dynamics>\n"
        "    </axis>\n"
        "  </joint>\n"
    )


HEADER = """<?xml version="1.0"?>
<!--
  UR5 (CB3) for Drake. GENERATED by generate_ur5_sdf.py from the standard DH table and the
  masses/CoMs of shared/design/PHYSICAL_DATA.md: edit the script, not this file.

  Conventions:
  - The frame of each link is DH frame i (base_link: frame 0 = the UR controller's base frame,
    also exposed as frame `base`; wrist_3_link: frame 6 = the flange, also exposed as `tool0`,
    z out of the flange). Joint i rotates about z of DH frame i-1. The zero configuration is the
    UR controller's zero; FK to tool0 equals the DH forward kinematics.
  - The model is not welded to the world: the user welds `base` to the world (world z up, so
    gravity acts along -z of base).
  - Inertias are solid-cylinder approximations about the published CoM (UR publishes none):
    shoulder r 0.06 L 0.15 (axis y1), upper arm r 0.055 L 0.425 (x2), forearm r 0.04 L 0.39225
    (x3), wrist 1/2 r 0.045 L 0.11 (z4/z5), wrist 3 r 0.0375 L 0.0254 (z6), base r 0.075 L 0.05.
  - Collision geometry (point contact, no hydroelastic) only on the forearm and the wrists, the
    parts that can reach a workpiece; the arm's links never collide with one another.
-->
"""


def generate() -> str:
    body = '<sdf version="1.9" xmlns:drake="http://drake.mit.edu">\n<model name="ur5">\n'
    for index in range(len(LINK_NAMES)):
        body += _link_xml(index)
        if index > 0:
            body += _joint_xml(index - 1)
    body += (
        '  <frame name="base" attached_to="base_link"><pose>0 0 0 0 0 0</pose></frame>\n'
        '  <frame name="tool0" attached_to="wrist_3_link"><pose>0 0 0 0 0 0</pose></frame>\n'
    )
    # One filter group that ignores itself: no self-collision inside the arm.
    members = "".join(
        f"    <drake:member>{name}</drake:member>\n"
        for name, data in zip(LINK_NAMES, LINKS, strict=True)
        if data.collisions
    )
    body += (
        '  <drake:collision_filter_group name="arm">\n'
        f"{members}"
        "    <drake:ignored_collision_filter_group>arm</drake:ignored_collision_filter_group>\n"
        "  </drake:collision_filter_group>\n"
    )
    body += "</model>\n</sdf>\n"
    return HEADER + body


def main() -> None:
    target = Path(__file__).with_name("ur5.sdf")
    target.write_text(generate())
    print(f"wrote {target}")


if __name__ == "__main__":
    main()
