"""The simulated vehicle's body: safehull's rigid-body model (1) with its attitude loop,
stepped n plant steps at a time in compiled code with a held (R_d, thrust), resting on the
floor z = 0."""

from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np

from safehull.plant.rigid_body import (
    attitude_control,
    ground_contact,
    make_rigid_scratch,
    step_rigid_rk4,
)


class Body(NamedTuple):
    """The vehicle's true state, advanced in place (ENU, body FLU)."""

    x: np.ndarray  # (3,) position, m
    v: np.ndarray  # (3,) velocity, m/s
    R: np.ndarray  # (3, 3) attitude, body to world
    omega: np.ndarray  # (3,) body rates, rad/s
    rotors: np.ndarray  # (4,) rotor speeds, rad/s
    rotor_cmd: np.ndarray  # (4,) their commands from the attitude loop


class BodyWork(NamedTuple):
    """Scratch of the stepping: zero disturbance, RK4 stages, the attitude error."""

    zeros: np.ndarray  # (3,)
    scratch: tuple  # plant.rigid_body's RK4 scratch
    attitude_error: np.ndarray  # (3,)


def make_body_work() -> BodyWork:
    return BodyWork(np.zeros(3), make_rigid_scratch(), np.zeros(3))


@nb.njit(cache=True, forceinline=False)
def fly_steps(n, dt, attitude_every, body, R_d, thrust, vp, gravity, drag, work):
    """n plant steps of dt of the rigid body (1) with a held (R_d, thrust), its attitude
    loop every ``attitude_every`` steps, on the floor z = 0; returns whether it rests on
    the floor at the end.

    body : Body (advanced in place); R_d : (3, 3); thrust : N; vp : VehicleParams;
    gravity, drag : (3,); work : BodyWork
    """
    resting = False
    z = work.zeros
    for k in range(n):
        if k % attitude_every == 0:
            attitude_control(body.R, body.omega, R_d, thrust, vp, work.attitude_error,
                             body.rotor_cmd)  # fmt: skip
        step_rigid_rk4(body.x, body.v, body.R, body.omega, body.rotors, body.rotor_cmd, vp,
                       gravity, drag, z, z, z, dt, work.scratch)  # fmt: skip
        resting = ground_contact(body.x, body.v, body.R, body.omega)
    return resting
