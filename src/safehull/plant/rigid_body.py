"""Rigid-body quadrotor (1) with rotors, and its attitude loop.

State per vehicle: position x, velocity v (world ENU), attitude R (body to world), body
rates Omega, and the four rotor speeds w_r. Each rotor pushes along the body z axis with
k_thrust w_r^2 and twists about it with dir_r k_moment w_r^2; rotor speeds follow their
commands with a first-order lag of time constant ``motor_tau`` (0: instantly). The same
drag rho v and lumped disturbance Delta(t) as in the translational model (2) act on the
translation:

    x' = v,  v' = (T/m) R e3 + g_bar + rho v + Delta,  R' = R Omega^,
    J Omega' = M - Omega x J Omega,  w_r' = (w_r,cmd - w_r) / tau.

The attitude loop is the geometric tracking law of Lee, Leok and McClamroch (2010) for a
held R_d (Omega_d = 0), with the gains scaled by J (as RotorPy's ``cmd_ctatt``):
M = J (-kp e_R - kd Omega) + Omega x J Omega, e_R = 1/2 vee(R_d^T R - R^T R_d). Thrust and
moment go to rotor speeds through the allocation matrix with the priorities of a flight
controller's mixer (roll/pitch, then thrust, then yaw; :func:`mix`).

The attitude is advanced on SO(3) with the exponential map, so R stays a rotation.
"""

from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np


class VehicleParams(NamedTuple):
    """Physical and inner-loop parameters of one vehicle type (SI units).

    mass : kg; inertia : (3,) principal moments, kg m^2
    rotor_xy : (4, 2) rotor positions in the body frame, m; rotor_dir : (4,) +-1
    k_thrust : N/(rad/s)^2; k_moment : N m/(rad/s)^2
    rotor_speed_min, rotor_speed_max : rad/s; motor_tau : s (0 = no lag)
    allocation_inv : (4, 4) maps [T, Mx, My, Mz] to the four rotor thrusts
    kp_att, kd_att : (3,) attitude gains, 1/s^2 and 1/s (moments are J-scaled)
    tilt_max : rad; thrust_min, thrust_max : N (from the rotor limits)
    """

    mass: float
    inertia: np.ndarray
    rotor_xy: np.ndarray
    rotor_dir: np.ndarray
    k_thrust: float
    k_moment: float
    rotor_speed_min: float
    rotor_speed_max: float
    motor_tau: float
    allocation_inv: np.ndarray
    kp_att: np.ndarray
    kd_att: np.ndarray
    tilt_max: float
    thrust_min: float
    thrust_max: float


def allocation_matrix(rotor_xy, rotor_dir, k_thrust, k_moment) -> np.ndarray:
    """[T, Mx, My, Mz] = A f for rotor thrusts f (all along body z)."""
    rotor_xy = np.asarray(rotor_xy, float)
    return np.vstack(
        [
            np.ones(4),
            rotor_xy[:, 1],
            -rotor_xy[:, 0],
            np.asarray(rotor_dir, float) * (k_moment / k_thrust),
        ]
    )


def vehicle_params(
    mass,
    inertia,
    rotor_xy,
    rotor_dir,
    k_thrust,
    k_moment,
    rotor_speed_min,
    rotor_speed_max,
    motor_tau,
    kp_att,
    kd_att,
    tilt_max,
) -> VehicleParams:
    """Assemble :class:`VehicleParams`, deriving the allocation and the thrust range."""
    A = allocation_matrix(rotor_xy, rotor_dir, k_thrust, k_moment)
    return VehicleParams(
        mass=float(mass),
        inertia=np.asarray(inertia, float).copy(),
        rotor_xy=np.ascontiguousarray(rotor_xy, float),
        rotor_dir=np.asarray(rotor_dir, float).copy(),
        k_thrust=float(k_thrust),
        k_moment=float(k_moment),
        rotor_speed_min=float(rotor_speed_min),
        rotor_speed_max=float(rotor_speed_max),
        motor_tau=float(motor_tau),
        allocation_inv=np.linalg.inv(A),
        kp_att=np.broadcast_to(np.asarray(kp_att, float), (3,)).copy(),
        kd_att=np.broadcast_to(np.asarray(kd_att, float), (3,)).copy(),
        tilt_max=float(tilt_max),
        thrust_min=4.0 * k_thrust * rotor_speed_min**2,
        thrust_max=4.0 * k_thrust * rotor_speed_max**2,
    )


def hover_rotor_speed(params: VehicleParams, gravity: float) -> float:
    """Rotor speed at which the four rotors carry the vehicle's weight, rad/s."""
    return float(np.sqrt(params.mass * gravity / (4.0 * params.k_thrust)))


@nb.njit(cache=True, inline="always")
def so3_exp_right(R, w0, w1, w2, out):
    """out = R exp(hat(w)) (Rodrigues), for a rotation vector w (rad)."""
    theta2 = w0 * w0 + w1 * w1 + w2 * w2
    if theta2 < 1e-16:
        a = 1.0 - theta2 / 6.0
        b = 0.5 - theta2 / 24.0
    else:
        theta = np.sqrt(theta2)
        a = np.sin(theta) / theta
        b = (1.0 - np.cos(theta)) / theta2
    # E = I + a K + b K^2, K = hat(w)
    e00 = 1.0 - b * (w1 * w1 + w2 * w2)
    e11 = 1.0 - b * (w0 * w0 + w2 * w2)
    e22 = 1.0 - b * (w0 * w0 + w1 * w1)
    e01 = -a * w2 + b * w0 * w1
    e10 = a * w2 + b * w0 * w1
    e02 = a * w1 + b * w0 * w2
    e20 = -a * w1 + b * w0 * w2
    e12 = -a * w0 + b * w1 * w2
    e21 = a * w0 + b * w1 * w2
    for r in range(3):
        r0, r1, r2 = R[r, 0], R[r, 1], R[r, 2]
        out[r, 0] = r0 * e00 + r1 * e10 + r2 * e20
        out[r, 1] = r0 * e01 + r1 * e11 + r2 * e21
        out[r, 2] = r0 * e02 + r1 * e12 + r2 * e22


@nb.njit(cache=True, inline="always")
def attitude_error(R, R_d, out):
    """e_R = 1/2 vee(R_d^T R - R^T R_d) (Lee et al. 2010), written into out (3,)."""
    # S = R_d^T R; e_R = 1/2 vee(S - S^T)
    s12 = R_d[0, 1] * R[0, 2] + R_d[1, 1] * R[1, 2] + R_d[2, 1] * R[2, 2]
    s21 = R_d[0, 2] * R[0, 1] + R_d[1, 2] * R[1, 1] + R_d[2, 2] * R[2, 1]
    s20 = R_d[0, 2] * R[0, 0] + R_d[1, 2] * R[1, 0] + R_d[2, 2] * R[2, 0]
    s02 = R_d[0, 0] * R[0, 2] + R_d[1, 0] * R[1, 2] + R_d[2, 0] * R[2, 2]
    s01 = R_d[0, 0] * R[0, 1] + R_d[1, 0] * R[1, 1] + R_d[2, 0] * R[2, 1]
    s10 = R_d[0, 1] * R[0, 0] + R_d[1, 1] * R[1, 0] + R_d[2, 1] * R[2, 0]
    out[0] = 0.5 * (s21 - s12)
    out[1] = 0.5 * (s02 - s20)
    out[2] = 0.5 * (s10 - s01)


@nb.njit(cache=True, forceinline=False, _nrt=False)
def attitude_control(R, omega, R_d, thrust, vp, e_R, rotor_cmd):
    """Geometric attitude law and allocation: rotor speed commands for (thrust, R_d).

    Parameters
    ----------
    R, R_d : (3, 3) current and desired attitude; omega : (3,) body rates, rad/s
    thrust : float, collective thrust command, N
    vp : VehicleParams
    e_R : (3,) scratch, receives the attitude error
    rotor_cmd : (4,) receives the commanded rotor speeds, rad/s (clipped to the limits)
    """
    attitude_error(R, R_d, e_R)
    J = vp.inertia
    jw0, jw1, jw2 = J[0] * omega[0], J[1] * omega[1], J[2] * omega[2]
    m0 = J[0] * (-vp.kp_att[0] * e_R[0] - vp.kd_att[0] * omega[0]) + (
        omega[1] * jw2 - omega[2] * jw1
    )
    m1 = J[1] * (-vp.kp_att[1] * e_R[1] - vp.kd_att[1] * omega[1]) + (
        omega[2] * jw0 - omega[0] * jw2
    )
    m2 = J[2] * (-vp.kp_att[2] * e_R[2] - vp.kd_att[2] * omega[2]) + (
        omega[0] * jw1 - omega[1] * jw0
    )
    mix(thrust, m0, m1, m2, vp, rotor_cmd)


@nb.njit(cache=True, inline="always")
def mix(thrust, m0, m1, m2, vp, rotor_cmd):
    """Rotor speed commands for a thrust (N) and body moments (N m), with priorities.

    Roll and pitch come first: the collective thrust is shifted (within the rotor limits)
    to make room for them, and they are scaled down only if their spread alone exceeds
    the range. Thrust comes next, yaw last: the yaw moment is scaled to what still fits.
    Plain allocation with clipping would let a large yaw demand (yaw authority is a few
    percent of the roll authority) take every rotor to a limit and lose the attitude.
    """
    A = vp.allocation_inv
    f_lo = vp.k_thrust * vp.rotor_speed_min**2
    f_hi = vp.k_thrust * vp.rotor_speed_max**2
    base_lo, base_hi = np.inf, -np.inf
    rp_lo, rp_hi = np.inf, -np.inf
    for r in range(4):
        rp = A[r, 1] * m0 + A[r, 2] * m1
        rp_lo, rp_hi = min(rp_lo, rp), max(rp_hi, rp)
        b = A[r, 0] * thrust
        base_lo, base_hi = min(base_lo, b + rp), max(base_hi, b + rp)
    scale = 1.0
    span = f_hi - f_lo
    if base_hi - base_lo > span:  # even shifted, roll/pitch do not fit: scale them
        scale = span / (base_hi - base_lo) * (1.0 - 1e-12)
        base_lo, base_hi = np.inf, -np.inf
        for r in range(4):
            b = A[r, 0] * thrust + scale * (A[r, 1] * m0 + A[r, 2] * m1)
            base_lo, base_hi = min(base_lo, b), max(base_hi, b)
    # The smallest uniform thrust shift that brings every rotor into [f_lo, f_hi].
    shift = 0.0
    if base_lo < f_lo:
        shift = f_lo - base_lo
    elif base_hi > f_hi:
        shift = f_hi - base_hi
    yaw_scale = 1.0
    for r in range(4):
        f = A[r, 0] * thrust + scale * (A[r, 1] * m0 + A[r, 2] * m1) + shift
        rotor_cmd[r] = f  # keep the force; speeds below
        y = A[r, 3] * m2
        if y > 0.0:
            yaw_scale = min(yaw_scale, max(0.0, (f_hi - f) / y))
        elif y < 0.0:
            yaw_scale = min(yaw_scale, max(0.0, (f_lo - f) / y))
    for r in range(4):
        f = rotor_cmd[r] + yaw_scale * A[r, 3] * m2
        speed = np.sqrt(f / vp.k_thrust) if f > 0.0 else 0.0
        rotor_cmd[r] = min(max(speed, vp.rotor_speed_min), vp.rotor_speed_max)


@nb.njit(cache=True, inline="always")
def _derivatives(R, v, omega, rotors, rotor_cmd, vp, gravity, drag, delta, dv, domega, drotors):
    thrust = 0.0
    mx = my = mz = 0.0
    for r in range(4):
        f = vp.k_thrust * rotors[r] * rotors[r]
        thrust += f
        mx += vp.rotor_xy[r, 1] * f
        my -= vp.rotor_xy[r, 0] * f
        mz += vp.rotor_dir[r] * vp.k_moment * rotors[r] * rotors[r]
        if vp.motor_tau > 0.0:
            drotors[r] = (rotor_cmd[r] - rotors[r]) / vp.motor_tau
        else:
            drotors[r] = 0.0
    a = thrust / vp.mass
    for k in range(3):
        dv[k] = a * R[k, 2] + gravity[k] + drag[k] * v[k] + delta[k]
    J = vp.inertia
    jw0, jw1, jw2 = J[0] * omega[0], J[1] * omega[1], J[2] * omega[2]
    domega[0] = (mx - (omega[1] * jw2 - omega[2] * jw1)) / J[0]
    domega[1] = (my - (omega[2] * jw0 - omega[0] * jw2)) / J[1]
    domega[2] = (mz - (omega[0] * jw1 - omega[1] * jw0)) / J[2]


class RigidScratch(NamedTuple):
    """Work arrays of :func:`step_rigid_rk4` (one set serves every vehicle in turn)."""

    R: np.ndarray  # (4, 3, 3) stage attitudes
    v: np.ndarray  # (4, 3) stage velocities
    omega: np.ndarray  # (4, 3)
    rotors: np.ndarray  # (4, 4)
    dv: np.ndarray  # (4, 3) stage derivatives
    domega: np.ndarray  # (4, 3)
    drotors: np.ndarray  # (4, 4)
    dtheta: np.ndarray  # (4, 3) Lie-algebra increments of the stages


def make_rigid_scratch() -> RigidScratch:
    return RigidScratch(
        np.zeros((4, 3, 3)),
        np.zeros((4, 3)),
        np.zeros((4, 3)),
        np.zeros((4, 4)),
        np.zeros((4, 3)),
        np.zeros((4, 3)),
        np.zeros((4, 4)),
        np.zeros((4, 3)),
    )


@nb.njit(cache=True, forceinline=False, _nrt=False)
def step_rigid_rk4(
    x, v, R, omega, rotors, rotor_cmd, vp, gravity, drag, delta0, delta_mid, delta1, dt, ws
):
    """Advance one vehicle by one RK4 step of (1) with held rotor commands, in place.

    Translation, body rates and rotor speeds take the classical RK4 stages; the attitude
    takes the Runge-Kutta-Munthe-Kaas stages of the same method (Munthe-Kaas 1998), so the
    step is fourth order and R stays on SO(3) to round-off.

    Parameters
    ----------
    x, v : (3,) world position and velocity; R : (3, 3); omega : (3,) body rates
    rotors : (4,) rotor speeds; rotor_cmd : (4,) held commands
    vp : VehicleParams; gravity : (3,) g_bar; drag : (3,) rho
    delta0, delta_mid, delta1 : (3,) Delta at t, t + dt/2, t + dt
    ws : RigidScratch
    """
    h = dt
    for k in range(3):
        ws.v[0, k] = v[k]
        ws.omega[0, k] = omega[k]
        for c in range(3):
            ws.R[0, k, c] = R[k, c]
    for r in range(4):
        ws.rotors[0, r] = rotors[r]
    fractions = (0.5, 0.5, 1.0)
    # RKMK4: stage attitudes R exp(theta_s); the algebra increments k_s = dexp^-1 of the
    # body rate, theta' = Omega + 1/2 theta x Omega + 1/12 theta x (theta x Omega)
    # (truncated where fourth order allows).
    t0 = t1 = t2 = 0.0  # theta of the current stage
    for s in range(4):
        delta = delta0 if s == 0 else (delta1 if s == 3 else delta_mid)
        _derivatives(
            ws.R[s],
            ws.v[s],
            ws.omega[s],
            ws.rotors[s],
            rotor_cmd,
            vp,
            gravity,
            drag,
            delta,
            ws.dv[s],
            ws.domega[s],
            ws.drotors[s],
        )
        o0, o1, o2 = ws.omega[s, 0], ws.omega[s, 1], ws.omega[s, 2]
        c0, c1, c2 = t1 * o2 - t2 * o1, t2 * o0 - t0 * o2, t0 * o1 - t1 * o0
        cc0, cc1, cc2 = t1 * c2 - t2 * c1, t2 * c0 - t0 * c2, t0 * c1 - t1 * c0
        ws.dtheta[s, 0] = o0 + 0.5 * c0 + cc0 / 12.0
        ws.dtheta[s, 1] = o1 + 0.5 * c1 + cc1 / 12.0
        ws.dtheta[s, 2] = o2 + 0.5 * c2 + cc2 / 12.0
        if s < 3:
            c = fractions[s] * h
            for k in range(3):
                ws.v[s + 1, k] = v[k] + c * ws.dv[s, k]
                ws.omega[s + 1, k] = omega[k] + c * ws.domega[s, k]
            for r in range(4):
                ws.rotors[s + 1, r] = rotors[r] + c * ws.drotors[s, r]
            t0, t1, t2 = c * ws.dtheta[s, 0], c * ws.dtheta[s, 1], c * ws.dtheta[s, 2]
            so3_exp_right(R, t0, t1, t2, ws.R[s + 1])
    w = h / 6.0
    for k in range(3):
        x[k] += w * (ws.v[0, k] + 2.0 * ws.v[1, k] + 2.0 * ws.v[2, k] + ws.v[3, k])
        v[k] += w * (ws.dv[0, k] + 2.0 * ws.dv[1, k] + 2.0 * ws.dv[2, k] + ws.dv[3, k])
        omega[k] += w * (
            ws.domega[0, k] + 2.0 * ws.domega[1, k] + 2.0 * ws.domega[2, k] + ws.domega[3, k]
        )
    rot0 = w * (ws.dtheta[0, 0] + 2.0 * ws.dtheta[1, 0] + 2.0 * ws.dtheta[2, 0] + ws.dtheta[3, 0])
    rot1 = w * (ws.dtheta[0, 1] + 2.0 * ws.dtheta[1, 1] + 2.0 * ws.dtheta[2, 1] + ws.dtheta[3, 1])
    rot2 = w * (ws.dtheta[0, 2] + 2.0 * ws.dtheta[1, 2] + 2.0 * ws.dtheta[2, 2] + ws.dtheta[3, 2])
    for r in range(4):
        if vp.motor_tau > 0.0:
            rotors[r] += w * (
                ws.drotors[0, r]
                + 2.0 * ws.drotors[1, r]
                + 2.0 * ws.drotors[2, r]
                + ws.drotors[3, r]
            )
        else:
            rotors[r] = rotor_cmd[r]
    so3_exp_right(ws.R[0], rot0, rot1, rot2, R)


@nb.njit(cache=True, inline="always")
def ground_contact(x, v, R, omega):
    """Keep a vehicle on the ground plane z = 0: no sinking, no sliding, level, at rest.

    Returns True if the vehicle is resting on the ground.
    """
    if x[2] > 0.0 or (x[2] == 0.0 and v[2] > 0.0):
        return False
    x[2] = 0.0
    for k in range(3):
        v[k] = 0.0 if k < 2 or v[k] < 0.0 else v[k]
        omega[k] = 0.0
    # Level the attitude, keep the heading.
    yaw = np.arctan2(R[1, 0], R[0, 0])
    c, s = np.cos(yaw), np.sin(yaw)
    R[0, 0], R[0, 1], R[0, 2] = c, -s, 0.0
    R[1, 0], R[1, 1], R[1, 2] = s, c, 0.0
    R[2, 0], R[2, 1], R[2, 2] = 0.0, 0.0, 1.0
    return True
