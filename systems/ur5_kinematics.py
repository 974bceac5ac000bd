"""The UR5's kinematics on its published DH table, and the UR's axis-angle rotations.

Two forward kinematics on purpose: `ur5_forward_kinematics` builds the whole transform with
matrix products (the emulator's TCP pose), `dh_tool_position` only the tool point on Python
floats (the safety supervisor's check, twice per control tick, where numpy's per-call overhead
on 3×3 products would dominate); each is the other's check in the tests.
"""

import math
from collections.abc import Sequence

import numpy as np

# Nominal UR5 (CB3) standard DH table (Universal Robots' published values), m and rad;
# per-unit calibration is not modelled here.
UR5_DH_D = (0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823)
UR5_DH_A = (0.0, -0.425, -0.39225, 0.0, 0.0, 0.0)
UR5_DH_ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)


def dh_transform(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    """Standard DH link transform."""
    ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def ur5_forward_kinematics(q: Sequence[float], tcp_offset_z: float = 0.0) -> np.ndarray:
    """Homogeneous transform base → TCP (tool flange plus `tcp_offset_z` along its z)."""
    transform = np.eye(4)
    for theta, d, a, alpha in zip(q, UR5_DH_D, UR5_DH_A, UR5_DH_ALPHA, strict=True):
        transform = transform @ dh_transform(theta, d, a, alpha)
    tool = np.eye(4)
    tool[2, 3] = tcp_offset_z
    return transform @ tool


def dh_rows(
    d: Sequence[float], a: Sequence[float], alpha: Sequence[float]
) -> tuple[tuple[float, float, float, float], ...]:
    """(d, a, cos alpha, sin alpha) per joint: the constant part of the DH chain."""
    return tuple(
        (float(di), float(ai), math.cos(al), math.sin(al))
        for di, ai, al in zip(d, a, alpha, strict=True)
    )


def dh_point(
    q: Sequence[float],
    rows: tuple[tuple[float, float, float, float], ...],
    tx: float,
    ty: float,
    tz: float,
) -> tuple[float, float, float]:
    """dh_tool_position on a `dh_rows` table, as three floats.

    The first joint starts from the identity and, with no tool offset, the last joint's
    rotation is never used: both are skipped. That only drops products with an exact 1 or 0
    (the same values, up to the sign of a zero)."""
    cos, sin = math.cos, math.sin
    (d0, a0, ca, sa), *rest = rows
    ct, st = cos(q[0]), sin(q[0])
    # After joint 0 (from the identity): p = [a ct, a st, d], R = the joint's own rotation.
    px, py, pz = a0 * ct, a0 * st, d0
    r00, r01, r02 = ct, -st * ca, st * sa
    r10, r11, r12 = st, ct * ca, -ct * sa
    r20, r21, r22 = 0.0, sa, ca
    no_tool = tx == 0.0 and ty == 0.0 and tz == 0.0
    last = len(rest) - 1
    for i, (theta, (di, ai, ca, sa)) in enumerate(zip(q[1:], rest, strict=True)):
        ct, st = cos(theta), sin(theta)
        # p += R [a ct, a st, d]
        lx, ly, lz = ai * ct, ai * st, di
        px += r00 * lx + r01 * ly + r02 * lz
        py += r10 * lx + r11 * ly + r12 * lz
        pz += r20 * lx + r21 * ly + r22 * lz
        if i == last and no_tool:
            return px, py, pz
        # R = R [[ct, -st ca, st sa], [st, ct ca, -ct sa], [0, sa, ca]]
        r00, r01, r02 = (
            r00 * ct + r01 * st,
            -r00 * st * ca + r01 * ct * ca + r02 * sa,
            r00 * st * sa - r01 * ct * sa + r02 * ca,
        )
        r10, r11, r12 = (
            r10 * ct + r11 * st,
            -r10 * st * ca + r11 * ct * ca + r12 * sa,
            r10 * st * sa - r11 * ct * sa + r12 * ca,
        )
        r20, r21, r22 = (
            r20 * ct + r21 * st,
            -r20 * st * ca + r21 * ct * ca + r22 * sa,
            r20 * st * sa - r21 * ct * sa + r22 * ca,
        )
    return (
        px + r00 * tx + r01 * ty + r02 * tz,
        py + r10 * tx + r11 * ty + r12 * tz,
        pz + r20 * tx + r21 * ty + r22 * tz,
    )


def dh_tool_position(
    q: Sequence[float],
    d: Sequence[float],
    a: Sequence[float],
    alpha: Sequence[float],
    tool_offset: Sequence[float] = (0.0, 0.0, 0.0),
) -> np.ndarray:
    """Position of `tool_offset` (flange frame) in the base frame, standard DH chain.

    Scalar arithmetic on purpose: it runs twice per control tick and numpy's per-call overhead
    on 3x3 products would dominate (about 5x slower)."""
    tx, ty, tz = (float(v) for v in tool_offset)
    return np.array(dh_point([float(v) for v in q], dh_rows(d, a, alpha), tx, ty, tz))


def axis_angle_to_rotation(rotation_vector: Sequence[float]) -> np.ndarray:
    """Rotation vector (UR's rx, ry, rz) → rotation matrix (Rodrigues' formula, on Python
    floats: it runs in every control tick that needs the TCP's orientation)."""
    rx, ry, rz = (float(v) for v in rotation_vector)
    angle = math.sqrt(rx * rx + ry * ry + rz * rz)
    if angle < 1e-12:
        return np.eye(3)
    x, y, z = rx / angle, ry / angle, rz / angle
    c, s = math.cos(angle), math.sin(angle)
    t = 1.0 - c
    return np.array(
        [
            [t * x * x + c, t * x * y - s * z, t * x * z + s * y],
            [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
            [t * x * z - s * y, t * y * z + s * x, t * z * z + c],
        ]
    )


def rotation_to_axis_angle(rotation: np.ndarray) -> np.ndarray:
    """Rotation matrix → rotation vector (UR's rx, ry, rz), angle in [0, pi]."""
    cos_angle = np.clip((np.trace(rotation) - 1.0) / 2.0, -1.0, 1.0)
    angle = float(np.arccos(cos_angle))
    skew = np.array(
        [
            rotation[2, 1] - rotation[1, 2],
            rotation[0, 2] - rotation[2, 0],
            rotation[1, 0] - rotation[0, 1],
        ]
    )  # = 2 sin(angle) k
    if angle < 1e-9:
        return np.zeros(3)
    if angle < 2.5:
        return skew / (2.0 * np.sin(angle)) * angle
    # Near pi the skew part vanishes: k k^T = (R + R^T - 2 cos I) / (2 (1 - cos)); take the
    # best-conditioned column and the sign that agrees with what is left of the skew part.
    outer = (rotation + rotation.T - 2.0 * cos_angle * np.eye(3)) / (2.0 * (1.0 - cos_angle))
    column = int(np.argmax(np.diag(outer)))
    axis = outer[:, column] / np.sqrt(outer[column, column])
    if axis @ skew < 0.0:
        axis = -axis
    return axis / np.linalg.norm(axis) * angle


def pose_from_transform(transform: np.ndarray) -> np.ndarray:
    """[x, y, z, rx, ry, rz] of a homogeneous transform."""
    return np.concatenate([transform[:3, 3], rotation_to_axis_angle(transform[:3, :3])])
