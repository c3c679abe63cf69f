"""Rotations and frames in one place: cross products, axis-angle rotations and
quaternions, used by the controller, the plants and the leaders alike.

Rotations are 3 x 3 matrices inside safehull; quaternions appear only at boundaries
(RotorPy, MAVLink), with their component order in the function's name.
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True, inline="always")
def cross3(a0, a1, a2, b0, b1, b2):
    """Components of a x b, for scalar components (allocation-free in compiled code)."""
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


def rotation_about(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix of ``angle`` (rad) about the unit ``axis`` (Rodrigues)."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


def quat_xyzw_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of a rotation matrix, w >= 0 (for RotorPy and MAVLink)."""
    R = np.asarray(R, dtype=float)
    trace = np.trace(R)
    if trace > 0:
        s = 2.0 * np.sqrt(1.0 + trace)
        q = np.array(
            [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s]
        )
    else:
        k = int(np.argmax(np.diag(R)))
        i, j = (k + 1) % 3, (k + 2) % 3
        s = 2.0 * np.sqrt(1.0 + R[k, k] - R[i, i] - R[j, j])
        q = np.zeros(4)
        q[k] = 0.25 * s
        q[i] = (R[i, k] + R[k, i]) / s
        q[j] = (R[j, k] + R[k, j]) / s
        q[3] = (R[j, i] - R[i, j]) / s
    q /= np.linalg.norm(q)
    return q if q[3] >= 0 else -q


def matrix_from_quat_xyzw(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion given as (x, y, z, w)."""
    x, y, z, w = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


# --- Frames at the boundary. safehull's world is ENU (x east, y north, z up) with bodies
# FLU (x forward, y left, z up); PX4 and MAVLink use NED worlds with FRD bodies. Every
# conversion between the two happens here, at the boundary, and nowhere else.

#: Maps an ENU vector to NED (and back: the matrix is its own inverse).
ENU_TO_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
#: Maps an FLU body vector to FRD (and back).
FLU_TO_FRD = np.diag([1.0, -1.0, -1.0])


def enu_to_ned(vector: np.ndarray) -> np.ndarray:
    """A world vector (..., 3) from ENU to NED: (e, n, u) -> (n, e, -u)."""
    return np.asarray(vector, dtype=float) @ ENU_TO_NED.T


def ned_to_enu(vector: np.ndarray) -> np.ndarray:
    """A world vector (..., 3) from NED to ENU: (n, e, d) -> (e, n, -d)."""
    return np.asarray(vector, dtype=float) @ ENU_TO_NED.T


def attitude_enu_flu_to_ned_frd(R: np.ndarray) -> np.ndarray:
    """An attitude (..., 3, 3), body FLU to world ENU, as body FRD to world NED."""
    return ENU_TO_NED @ np.asarray(R, dtype=float) @ FLU_TO_FRD


def attitude_ned_frd_to_enu_flu(R: np.ndarray) -> np.ndarray:
    """An attitude (..., 3, 3), body FRD to world NED, as body FLU to world ENU."""
    return ENU_TO_NED @ np.asarray(R, dtype=float) @ FLU_TO_FRD


def yaw_enu_to_ned(yaw: float) -> float:
    """Heading from east, counter-clockwise (ENU), to heading from north, clockwise (NED),
    in rad, wrapped to (-pi, pi]."""
    return float(-np.angle(np.exp(-1j * (np.pi / 2 - yaw))))


def quat_wxyz_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w >= 0, MAVLink's component order."""
    x, y, z, w = quat_xyzw_from_matrix(R)
    return np.array([w, x, y, z])


def matrix_from_quat_wxyz(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion given as (w, x, y, z)."""
    w, x, y, z = np.asarray(q, dtype=float)
    return matrix_from_quat_xyzw(np.array([x, y, z, w]))


@nb.njit(cache=True, forceinline=False)
def quat_wxyz_into(R, out):
    """Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix into ``out`` (4,), in
    compiled code (Shepperd's method, as :func:`quat_xyzw_from_matrix`)."""
    trace = R[0, 0] + R[1, 1] + R[2, 2]
    if trace > 0.0:
        s = 2.0 * np.sqrt(1.0 + trace)
        w, x, y, z = (
            0.25 * s,
            (R[2, 1] - R[1, 2]) / s,
            (R[0, 2] - R[2, 0]) / s,
            (R[1, 0] - R[0, 1]) / s,
        )
    elif R[0, 0] >= R[1, 1] and R[0, 0] >= R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        w, x, y, z = (
            (R[2, 1] - R[1, 2]) / s,
            0.25 * s,
            (R[0, 1] + R[1, 0]) / s,
            (R[0, 2] + R[2, 0]) / s,
        )
    elif R[1, 1] >= R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        w, x, y, z = (
            (R[0, 2] - R[2, 0]) / s,
            (R[0, 1] + R[1, 0]) / s,
            0.25 * s,
            (R[1, 2] + R[2, 1]) / s,
        )
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        w, x, y, z = (
            (R[1, 0] - R[0, 1]) / s,
            (R[0, 2] + R[2, 0]) / s,
            (R[1, 2] + R[2, 1]) / s,
            0.25 * s,
        )
    norm = np.sqrt(w * w + x * x + y * y + z * z)
    sign = 1.0 if w >= 0.0 else -1.0
    out[0], out[1], out[2], out[3] = (
        sign * w / norm,
        sign * x / norm,
        sign * y / norm,
        sign * z / norm,
    )
