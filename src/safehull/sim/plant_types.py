"""The plants the simulation loop is compiled for, one NamedTuple type each.

The loop never branches on the plant: :func:`advance_plant` and :func:`command_attitude`
pick the implementation by the plant's type, in Python (a table) and in compiled code
(numba overloads reading the same table at compile time), so each plant type gets its own
compiled loop. A new plant is a new type with its entries in the two tables.
"""

from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np
from numba.extending import overload

from safehull.control.attitude import TILT_SATURATED, collective_thrust, desired_attitude
from safehull.plant.rigid_body import attitude_control, ground_contact, step_rigid_rk4
from safehull.plant.translational import step_euler, step_rk4
from safehull.sim.counters import (
    C_ATTITUDE_TICKS,
    C_MIN_BODY_Z,
    C_THRUST_SATURATED,
    C_TILT_SATURATED,
)


class PointMassRK4(NamedTuple):
    """The translational model (2), classical RK4 with Delta at the stage times."""

    gravity: np.ndarray  # (3,) g_bar
    drag: np.ndarray  # (N, 3) rho


class PointMassEuler(NamedTuple):
    """The translational model (2), explicit Euler (for comparison with the paper)."""

    gravity: np.ndarray
    drag: np.ndarray


class RigidBody(NamedTuple):
    """The rigid body (1) with rotors and its attitude loop tracking R_d of (3)-(4)."""

    gravity: np.ndarray
    drag: np.ndarray
    vehicle: tuple  # VehicleParams
    attitude_every: int  # plant steps per attitude-loop update
    yaw: float  # commanded yaw, rad
    ground: bool  # contact at z = 0
    scratch: tuple  # RigidScratch


class PeerVehicles(NamedTuple):
    """Vehicles stepped by a peer simulator: only their commands (thrust, R_d) are ours."""

    vehicle: tuple
    yaw: float


@nb.njit(cache=True, inline="always")
def thrust_commands(vehicle, plant_state, ctrl, counters):
    """Collective thrust of each vehicle for its command u and its current attitude."""
    for i in range(plant_state.x.shape[0]):
        thrust, saturated = collective_thrust(
            ctrl.u[i], vehicle.mass, plant_state.R[i], vehicle.thrust_min, vehicle.thrust_max
        )
        ctrl.thrust[i] = thrust
        counters[C_ATTITUDE_TICKS] += 1
        if saturated:
            counters[C_THRUST_SATURATED] += 1


# --- advance_plant: one plant step of dt with the held commands, in place. ps.delta holds
# Delta at t, t + dt/2, t + dt.


@nb.njit(cache=True, inline="always")
def _advance_point_mass_rk4(plant, k, dt, ps, ctrl, counters):
    for i in range(ps.x.shape[0]):
        step_rk4(
            ps.x[i],
            ps.v[i],
            ctrl.u[i],
            plant.gravity,
            plant.drag[i],
            ps.delta[0, i],
            ps.delta[1, i],
            ps.delta[2, i],
            dt,
        )


@nb.njit(cache=True, inline="always")
def _advance_point_mass_euler(plant, k, dt, ps, ctrl, counters):
    for i in range(ps.x.shape[0]):
        step_euler(ps.x[i], ps.v[i], ctrl.u[i], plant.gravity, plant.drag[i], ps.delta[0, i], dt)


@nb.njit(cache=True, inline="always")
def _advance_rigid_body(plant, k, dt, ps, ctrl, counters):
    vp = plant.vehicle
    n = ps.x.shape[0]
    if k % plant.attitude_every == 0:
        thrust_commands(vp, ps, ctrl, counters)
        for i in range(n):
            attitude_control(
                ps.R[i],
                ps.omega[i],
                ctrl.R_d[i],
                ctrl.thrust[i],
                vp,
                ps.attitude_error,
                ps.rotor_cmd[i],
            )
    for i in range(n):
        step_rigid_rk4(
            ps.x[i],
            ps.v[i],
            ps.R[i],
            ps.omega[i],
            ps.rotors[i],
            ps.rotor_cmd[i],
            vp,
            plant.gravity,
            plant.drag[i],
            ps.delta[0, i],
            ps.delta[1, i],
            ps.delta[2, i],
            dt,
            plant.scratch,
        )
        if plant.ground:
            ground_contact(ps.x[i], ps.v[i], ps.R[i], ps.omega[i])
        counters[C_MIN_BODY_Z] = min(counters[C_MIN_BODY_Z], ps.R[i, 2, 2])


# --- command_attitude: the thrust direction and desired attitude (3)-(4) of every
# follower's command, for a plant with attitude.


@nb.njit(cache=True, inline="always")
def _attitude_map(plant, ctrl, counters):
    vp = plant.vehicle
    for i in range(ctrl.u.shape[0]):
        flags = desired_attitude(ctrl.u[i], vp.mass, plant.yaw, vp.tilt_max, ctrl.R_d[i])
        if flags & TILT_SATURATED:
            counters[C_TILT_SATURATED] += 1


@nb.njit(cache=True, inline="always")
def _no_attitude(plant, ctrl, counters):
    pass


ADVANCE = {
    PointMassRK4: _advance_point_mass_rk4,
    PointMassEuler: _advance_point_mass_euler,
    RigidBody: _advance_rigid_body,
}
ATTITUDE = {
    PointMassRK4: _no_attitude,
    PointMassEuler: _no_attitude,
    RigidBody: _attitude_map,
    PeerVehicles: _attitude_map,
}


def advance_plant(plant, k, dt, ps, ctrl, counters):
    """Advance every vehicle by one plant step of dt with the held commands, in place."""
    return ADVANCE[type(plant)](plant, k, dt, ps, ctrl, counters)


def command_attitude(plant, ctrl, counters):
    """R_d (3)-(4) of every follower's command for a plant with attitude; nothing for a
    point mass."""
    return ATTITUDE[type(plant)](plant, ctrl, counters)


@overload(advance_plant)
def _advance_plant_overload(plant, k, dt, ps, ctrl, counters):
    impl = ADVANCE.get(getattr(plant, "instance_class", None))
    return None if impl is None else impl.py_func


@overload(command_attitude)
def _command_attitude_overload(plant, ctrl, counters):
    impl = ATTITUDE.get(getattr(plant, "instance_class", None))
    return None if impl is None else impl.py_func
