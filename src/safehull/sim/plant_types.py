"""The plants the simulation loop drives, as one NamedTuple type with a ``kind``.

Every plant is a :class:`Plant`; :func:`advance_plant` and :func:`command_attitude` branch
on its ``kind`` (a constant per run: the branch is predicted every step). One type, not
one type per plant, because numba compiles the whole inlined loop (the control law, the
QP, the recorder) once per argument type: four plant types cost four compilations of
the loop, ~80 s each on a 2-core machine, for branches that cost nothing at run time.
A new plant is a new kind with its branch in the two functions.
"""

from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np

from safehull.control.attitude import TILT_SATURATED, collective_thrust, desired_attitude
from safehull.plant.rigid_body import (
    VehicleParams,
    attitude_control,
    ground_contact,
    make_rigid_scratch,
    step_rigid_rk4,
)
from safehull.plant.translational import step_euler, step_rk4
from safehull.sim.counters import (
    C_ATTITUDE_TICKS,
    C_MIN_BODY_Z,
    C_THRUST_SATURATED,
    C_TILT_SATURATED,
)

#: The translational model (2), classical RK4 with Delta at the stage times.
POINT_MASS_RK4 = 0
#: The translational model (2), explicit Euler (for comparison with the paper).
POINT_MASS_EULER = 1
#: The rigid body (1) with rotors and its attitude loop tracking R_d of (3)-(4).
RIGID_BODY = 2
#: Vehicles stepped by a peer simulator (RotorPy): only their commands (thrust, R_d) are ours.
PEER_VEHICLES = 3

PLANT_KINDS = {
    "point-mass-rk4": POINT_MASS_RK4,
    "point-mass-euler": POINT_MASS_EULER,
    "rigid-body": RIGID_BODY,
    "peer": PEER_VEHICLES,
}


class Plant(NamedTuple):
    """A plant's kind and constants. Every kind carries every field, so that all share one
    compiled type; a field its kind does not read holds a value of the right type
    (:func:`no_vehicle`, zeros) that no branch for that kind reads."""

    kind: int  # POINT_MASS_RK4, POINT_MASS_EULER, RIGID_BODY or PEER_VEHICLES
    gravity: np.ndarray  # (3,) g_bar, m/s^2
    drag: np.ndarray  # (N, 3) rho, 1/s
    vehicle: tuple  # VehicleParams (rigid body, peer)
    attitude_every: int  # plant steps per attitude-loop update (rigid body)
    yaw: float  # commanded yaw, rad (rigid body, peer)
    ground: bool  # contact at z = 0 (rigid body)
    scratch: tuple  # RigidScratch (rigid body)


def no_vehicle() -> VehicleParams:
    """A VehicleParams of the right field types for a plant without one (never read)."""
    return VehicleParams(
        0.0, np.zeros(3), np.zeros((4, 2)), np.zeros(4), 0.0, 0.0, 0.0, 0.0, 0.0,
        np.zeros((4, 4)), np.zeros(3), np.zeros(3), 0.0, 0.0, 0.0,
    )  # fmt: skip


def make_plant_of(kind: int, gravity, drag, vehicle=None, attitude_every: int = 1,
                  yaw: float = 0.0, ground: bool = False) -> Plant:  # fmt: skip
    """A :class:`Plant` with its fields cast to the one type the loop is compiled for."""
    if kind not in PLANT_KINDS.values():
        raise ValueError(f"unknown plant kind {kind!r}")
    return Plant(
        int(kind), np.ascontiguousarray(gravity, dtype=float),
        np.ascontiguousarray(drag, dtype=float),
        no_vehicle() if vehicle is None else vehicle, int(attitude_every), float(yaw),
        bool(ground), make_rigid_scratch(),
    )  # fmt: skip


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


@nb.njit(cache=True, inline="always")
def advance_point_masses(plant, dt, ps, ctrl, first, last):
    """Advance point-mass vehicles first <= i < last by one plant step (a thread's block,
    sim.crew; each vehicle on its own state alone)."""
    if plant.kind == POINT_MASS_RK4:
        for i in range(first, last):
            step_rk4(ps.x[i], ps.v[i], ctrl.u[i], plant.gravity, plant.drag[i], ps.delta[0, i],
                     ps.delta[1, i], ps.delta[2, i], dt)  # fmt: skip
    else:
        for i in range(first, last):
            step_euler(ps.x[i], ps.v[i], ctrl.u[i], plant.gravity, plant.drag[i],
                       ps.delta[0, i], dt)  # fmt: skip


@nb.njit(cache=True, inline="always")
def advance_plant(plant, k, dt, ps, ctrl, counters):
    """Advance every vehicle by one plant step of dt with the held commands, in place
    (ps.delta holds Delta at t, t + dt/2, t + dt). A peer's vehicles are advanced by the
    peer: this computes their thrust commands."""
    if plant.kind == POINT_MASS_RK4 or plant.kind == POINT_MASS_EULER:
        advance_point_masses(plant, dt, ps, ctrl, 0, ps.x.shape[0])
    elif plant.kind == RIGID_BODY:
        _advance_rigid_body(plant, k, dt, ps, ctrl, counters)
    else:
        thrust_commands(plant.vehicle, ps, ctrl, counters)


@nb.njit(cache=True, inline="always")
def command_attitude(plant, ctrl, counters):
    """R_d (3)-(4) of every follower's command for a plant with attitude; nothing for a
    point mass."""
    if plant.kind == RIGID_BODY or plant.kind == PEER_VEHICLES:
        vp = plant.vehicle
        for i in range(ctrl.u.shape[0]):
            flags = desired_attitude(ctrl.u[i], vp.mass, plant.yaw, vp.tilt_max, ctrl.R_d[i])
            if flags & TILT_SATURATED:
                counters[C_TILT_SATURATED] += 1
