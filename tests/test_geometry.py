"""Frames at the boundary (ENU/FLU inside, NED/FRD for PX4 and MAVLink) and quaternions,
with attitudes whose conversions are known by hand."""

from __future__ import annotations

import numpy as np
import pytest

from safehull.geometry import (
    attitude_enu_flu_to_ned_frd,
    attitude_ned_frd_to_enu_flu,
    enu_to_ned,
    matrix_from_quat_wxyz,
    ned_to_enu,
    quat_wxyz_from_matrix,
    rotation_about,
    yaw_enu_to_ned,
)


def test_vectors():
    np.testing.assert_array_equal(enu_to_ned([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])
    np.testing.assert_array_equal(ned_to_enu([2.0, 1.0, -3.0]), [1.0, 2.0, 3.0])


def test_level_vehicle_facing_east_is_yaw_90_degrees_in_ned():
    """Identity in ENU/FLU: nose east, left north, up. In NED/FRD: nose (0, 1, 0), right
    wing south (-1, 0, 0), belly down (0, 0, 1), a yaw of +90 deg about NED's down axis."""
    R = attitude_enu_flu_to_ned_frd(np.eye(3))
    np.testing.assert_array_equal(R, [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(quat_wxyz_from_matrix(R), [np.sqrt(0.5), 0, 0, np.sqrt(0.5)])
    assert yaw_enu_to_ned(0.0) == pytest.approx(np.pi / 2)
    assert yaw_enu_to_ned(np.pi / 2) == pytest.approx(0.0)  # facing north in both
    assert yaw_enu_to_ned(np.pi) == pytest.approx(-np.pi / 2)  # west


def test_rolled_vehicle():
    """Rolled 30 deg right wing down (in FLU a positive rotation about the body x axis,
    lifting the left wing), nose north: its FRD right axis points down by sin 30 deg."""
    R_enu = rotation_about(np.array([0.0, 0.0, 1.0]), np.pi / 2) @ rotation_about(
        np.array([1.0, 0.0, 0.0]), np.pi / 6
    )
    R_ned = attitude_enu_flu_to_ned_frd(R_enu)
    right_ned = R_ned @ np.array([0.0, 1.0, 0.0])
    assert right_ned[2] == pytest.approx(np.sin(np.pi / 6))  # below the horizon (NED z down)
    np.testing.assert_allclose(R_ned[:, 0], [1.0, 0.0, 0.0], atol=1e-15)  # nose north


def test_round_trips(rng):
    for _ in range(50):
        axis = rng.normal(size=3)
        R = rotation_about(axis / np.linalg.norm(axis), rng.uniform(-np.pi, np.pi))
        back = attitude_ned_frd_to_enu_flu(attitude_enu_flu_to_ned_frd(R))
        np.testing.assert_allclose(back, R, atol=1e-15)
        ned = attitude_enu_flu_to_ned_frd(R)
        assert np.linalg.det(ned) == pytest.approx(1.0)  # still a rotation
        np.testing.assert_allclose(matrix_from_quat_wxyz(quat_wxyz_from_matrix(ned)), ned,
                                   atol=1e-14)  # fmt: skip
        v = rng.normal(size=3)
        np.testing.assert_array_equal(ned_to_enu(enu_to_ned(v)), v)
        # a body vector maps the same either way round
        np.testing.assert_allclose(
            enu_to_ned(R @ v), ned @ (np.diag([1.0, -1.0, -1.0]) @ v), atol=1e-14
        )
