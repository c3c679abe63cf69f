"""Thrust and attitude from u (3)-(4), the rigid-body plant (1) and its attitude loop."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from safehull.control.attitude import (
    SINGULAR_HEADING,
    SINGULAR_THRUST,
    TILT_SATURATED,
    collective_thrust,
    desired_attitude,
)
from safehull.geometry import matrix_from_quat_xyzw, quat_xyzw_from_matrix
from safehull.plant.rigid_body import (
    attitude_control,
    attitude_error,
    hover_rotor_speed,
    make_rigid_scratch,
    step_rigid_rk4,
    vehicle_params,
)

G = 9.81


def quad(motor_tau=0.0):
    d = 0.17 / np.sqrt(2)
    return vehicle_params(
        mass=0.5,
        inertia=[3.65e-3, 3.68e-3, 7.03e-3],
        rotor_xy=[[d, d], [d, -d], [-d, -d], [-d, d]],
        rotor_dir=[1, -1, 1, -1],
        k_thrust=5.57e-6,
        k_moment=1.36e-7,
        rotor_speed_min=0.0,
        rotor_speed_max=1500.0,
        motor_tau=motor_tau,
        kp_att=544.0,
        kd_att=46.64,
        tilt_max=np.radians(60),
    )


def random_rotation(rng, max_angle=np.pi):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = rng.uniform(0, max_angle)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def test_desired_attitude_orthonormal_and_aligned(rng):
    R = np.zeros((3, 3))
    for _ in range(2000):
        u = rng.normal(size=3) * 3 + np.array([0, 0, G])
        yaw = rng.uniform(-np.pi, np.pi)
        flags = desired_attitude(u, 0.5, yaw, np.radians(80), R)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
        if not flags & TILT_SATURATED:
            np.testing.assert_allclose(R[:, 2], u / np.linalg.norm(u), atol=1e-12)  # (3)
        # (4): Y_d is orthogonal to X_c, so the heading X_c lies in the X_d-Z_d plane.
        assert abs(R[:, 1] @ [np.cos(yaw), np.sin(yaw), 0]) < 1e-12
        assert R[:, 0] @ [np.cos(yaw), np.sin(yaw), 0] > 0


def test_desired_attitude_singular_and_saturated_cases():
    R = np.zeros((3, 3))
    assert desired_attitude(np.zeros(3), 0.5, 0.3, 1.0, R) & SINGULAR_THRUST
    np.testing.assert_allclose(R[:, 2], [0, 0, 1])
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    # Z_d parallel to X_c (a horizontal thrust along the heading, tilt limit at 90 deg).
    flags = desired_attitude(np.array([2.0, 0.0, 0.0]), 0.5, 0.0, np.pi / 2, R)
    assert flags & SINGULAR_HEADING
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(R[:, 2], [1, 0, 0], atol=1e-12)
    # Tilt limit keeps the horizontal direction and caps the angle.
    flags = desired_attitude(np.array([30.0, 40.0, 5.0]), 0.5, 0.0, np.radians(30), R)
    assert flags & TILT_SATURATED
    assert np.degrees(np.arccos(R[2, 2])) == pytest.approx(30.0)
    np.testing.assert_allclose(R[:2, 2] / np.linalg.norm(R[:2, 2]), [0.6, 0.8])
    # Pointing down is tilted back too, never flipped.
    flags = desired_attitude(np.array([0.0, 0.0, -5.0]), 0.5, 0.0, np.radians(30), R)
    assert flags & TILT_SATURATED and R[2, 2] > 0.8


def test_collective_thrust_projection_and_limits():
    R = np.eye(3)
    assert collective_thrust(np.array([1.0, 0, G]), 0.5, R, 0.0, 20.0) == (0.5 * G, False)
    assert collective_thrust(np.array([0, 0, 100.0]), 0.5, R, 0.0, 20.0) == (20.0, True)
    assert collective_thrust(np.array([0, 0, -1.0]), 0.5, R, 0.0, 20.0) == (0.0, True)


def test_quaternion_round_trip(rng):
    for _ in range(200):
        R = random_rotation(rng)
        q = quat_xyzw_from_matrix(R)
        assert q[3] >= 0
        np.testing.assert_allclose(matrix_from_quat_xyzw(q), R, atol=1e-12)


def _simulate(vp, x, v, R, omega, rotors, seconds, dt, R_d=None, thrust=None, rotor_cmd=None):
    ws = make_rigid_scratch()
    zero, gravity, drag = np.zeros(3), np.array([0, 0, -G]), np.zeros(3)
    e_R = np.zeros(3)
    cmd = np.zeros(4) if rotor_cmd is None else rotor_cmd.copy()
    errors = []
    for _ in range(int(round(seconds / dt))):
        if R_d is not None:
            attitude_control(R, omega, R_d, thrust, vp, e_R, cmd)
            errors.append(np.linalg.norm(e_R))
        step_rigid_rk4(x, v, R, omega, rotors, cmd, vp, gravity, drag, zero, zero, zero, dt, ws)
    return np.array(errors)


def test_hover_is_an_equilibrium():
    vp = quad(motor_tau=0.02)
    w_h = hover_rotor_speed(vp, G)
    x, v, R, omega = np.array([1.0, 2.0, 3.0]), np.zeros(3), np.eye(3), np.zeros(3)
    rotors = np.full(4, w_h)
    _simulate(vp, x, v, R, omega, rotors, 10.0, 1e-3, R_d=np.eye(3), thrust=vp.mass * G)
    np.testing.assert_allclose(x, [1.0, 2.0, 3.0], atol=1e-9)
    np.testing.assert_allclose(R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(rotors, w_h, rtol=1e-12)


def test_attitude_loop_converges_from_large_errors(rng):
    vp = quad(motor_tau=0.005)
    for _ in range(10):
        R = random_rotation(rng, np.radians(170))
        R_d = random_rotation(rng, np.radians(40))
        omega = rng.normal(size=3) * 3
        rotors = np.full(4, hover_rotor_speed(vp, G))
        errors = _simulate(
            vp, np.zeros(3), np.zeros(3), R, omega, rotors, 4.0, 1e-3, R_d=R_d, thrust=vp.mass * G
        )
        assert errors[-1] < 1e-4
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        e = np.zeros(3)
        attitude_error(R, R_d, e)
        assert np.linalg.norm(e) < 1e-4


def test_rk4_on_so3_against_solve_ivp_quaternions():
    """Independent check: the same vehicle as a quaternion ODE integrated by scipy with
    tight tolerances, under a constant, asymmetric rotor command."""
    vp = quad(motor_tau=0.03)
    cmd = np.array([1000.0, 900.0, 1040.0, 980.0])
    x, v, R, omega = np.zeros(3), np.array([0.5, 0.0, 0.2]), np.eye(3), np.array([0.3, -0.2, 0.1])
    rotors = np.full(4, 950.0)
    s0 = np.concatenate([x, v, quat_xyzw_from_matrix(R), omega, rotors])
    J = vp.inertia

    def f(_, s):
        q = s[6:10] / np.linalg.norm(s[6:10])
        Rq = matrix_from_quat_xyzw(q)
        w, r = s[10:13], s[13:17]
        thrusts = vp.k_thrust * r**2
        M = np.array(
            [
                vp.rotor_xy[:, 1] @ thrusts,
                -vp.rotor_xy[:, 0] @ thrusts,
                vp.rotor_dir @ (vp.k_moment * r**2),
            ]
        )
        dv = thrusts.sum() / vp.mass * Rq[:, 2] + np.array([0, 0, -G])
        qx, qy, qz, qw = q
        dq = 0.5 * np.array(
            [
                qw * w[0] + qy * w[2] - qz * w[1],
                qw * w[1] + qz * w[0] - qx * w[2],
                qw * w[2] + qx * w[1] - qy * w[0],
                -qx * w[0] - qy * w[1] - qz * w[2],
            ]
        )
        dw = (M - np.cross(w, J * w)) / J
        return np.concatenate([s[3:6], dv, dq, dw, (cmd - r) / vp.motor_tau])

    ref = solve_ivp(f, (0, 2.0), s0, rtol=1e-11, atol=1e-12, method="DOP853").y[:, -1]
    _simulate(vp, x, v, R, omega, rotors, 2.0, 1e-3, rotor_cmd=cmd)
    np.testing.assert_allclose(x, ref[:3], atol=1e-7)
    np.testing.assert_allclose(R, matrix_from_quat_xyzw(ref[6:10]), atol=1e-8)
    np.testing.assert_allclose(omega, ref[10:13], atol=1e-7)


def test_mixer_reproduces_a_feasible_wrench_and_prioritizes_roll_pitch(rng):
    from safehull.plant.rigid_body import allocation_matrix, mix

    vp = quad()
    A = allocation_matrix(vp.rotor_xy, vp.rotor_dir, vp.k_thrust, vp.k_moment)
    cmd = np.zeros(4)
    for _ in range(200):  # inside the limits the wrench is delivered exactly
        T = rng.uniform(3.0, 8.0)
        M = rng.normal(size=3) * np.array([0.05, 0.05, 0.005])
        mix(T, M[0], M[1], M[2], vp, cmd)
        np.testing.assert_allclose(A @ (vp.k_thrust * cmd**2), [T, *M], rtol=1e-9, atol=1e-12)
    # A yaw demand far beyond the yaw authority is cut, roll and pitch are kept.
    mix(5.0, 0.05, -0.03, 10.0, vp, cmd)
    wrench = A @ (vp.k_thrust * cmd**2)
    np.testing.assert_allclose(wrench[:3], [5.0, 0.05, -0.03], rtol=1e-9)
    assert 0 < wrench[3] < 10.0
    # Roll beyond what the thrust leaves room for: thrust is shifted before roll is cut.
    mix(0.5, 0.2, 0.0, 0.0, vp, cmd)
    wrench = A @ (vp.k_thrust * cmd**2)
    assert wrench[1] == pytest.approx(0.2) and wrench[0] > 0.5


def test_ground_contact_rest_and_take_off():
    from safehull.plant.rigid_body import ground_contact

    vp = quad(motor_tau=0.02)
    ws = make_rigid_scratch()
    x, v, R, omega = np.zeros(3), np.zeros(3), np.eye(3), np.zeros(3)
    gravity, zero = np.array([0, 0, -G]), np.zeros(3)
    idle = np.full(4, 200.0)
    for _ in range(500):  # idle: weight wins, the vehicle stays on the ground
        step_rigid_rk4(
            x, v, R, omega, idle.copy(), idle, vp, gravity, zero, zero, zero, zero, 1e-3, ws
        )
        assert ground_contact(x, v, R, omega)
    assert x[2] == 0.0 and v[2] == 0.0
    climb = np.full(4, 1.1 * hover_rotor_speed(vp, G))
    rotors = climb.copy()
    for _ in range(1000):
        step_rigid_rk4(x, v, R, omega, rotors, climb, vp, gravity, zero, zero, zero, zero, 1e-3, ws)
        ground_contact(x, v, R, omega)
    assert x[2] > 0.1 and v[2] > 0


def test_case2_on_the_rigid_body():
    """paper-ecbf-rigid: the filter still keeps every pair apart and the command inside the
    bound, the team returns into the hull, and the vehicle's limits are reported."""
    import safehull

    res = safehull.simulate(safehull.load_scenario("paper-ecbf-rigid"))
    m = res.metrics
    assert m["status"] == "ok" and m["plant"] == "rigid_body"
    assert m["collision_steps"] == 0 and m["min_safety_margin_m"] > 0.2
    assert m["max_input_violation"] == 0.0
    assert m["containment_error_final_max_m"] < 0.02
    assert 25.0 < m["max_tilt_deg"] < 45.0  # R tracks R_d, whose tilt is capped at 35 deg
    R = res["attitude"]
    np.testing.assert_allclose(
        np.einsum("tnji,tnjk->tnik", R, R), np.broadcast_to(np.eye(3), R.shape), atol=1e-9
    )
    assert res["thrust"].min() > 0


def test_eso_faster_than_the_attitude_loop_is_rejected():
    import safehull
    from safehull.config.errors import ScenarioError

    with pytest.raises(ScenarioError, match="observers.eso_bandwidth"):
        safehull.load_scenario("paper-ecbf-rigid", {"observers.eso_bandwidth": 20.0})
    with pytest.raises(ScenarioError, match="vehicle: required"):
        safehull.load_scenario("paper-ecbf", {"plant": "rigid_body"})
    with pytest.raises(ScenarioError, match="rotor_speed_max"):
        safehull.load_scenario("paper-ecbf-rigid", {"vehicle.rotor_speed_max": 400.0})


def test_experiment_takes_off_flies_the_patterns_and_lands():
    """Sec. 5 on the rigid body: take-off from the floor, line -> triangle -> line in the
    8 m x 8 m arena with D_s = 0.8 m and alpha = 1.5, gusts, landing."""
    import safehull

    res = safehull.simulate(safehull.load_scenario("experiment"))
    m = res.metrics
    assert m["status"] == "ok" and m["collision_steps"] == 0
    assert m["max_input_violation"] == 0.0
    assert np.abs(res["a"]).max() <= 1.5 + 1e-9
    x, t = res["x"], res["t"]
    assert np.abs(x[..., :2]).max() <= 4.0  # inside the arena
    assert np.all(x[t < 1.0, :, 2] < 0.05)  # still on the floor before take-off
    cruise = (t > 12.0) & (t < 30.0)
    np.testing.assert_allclose(x[cruise, :, 2], 1.5, atol=0.05)
    assert np.all(x[-1, :, 2] < 0.01)  # landed
    assert np.all(x[..., 2] >= 0.0)  # never below the floor
    err = np.linalg.norm(x - res["x_desired"], axis=-1)
    assert err[(t > 18) & (t < 22)].max() < 0.05  # in the triangle
