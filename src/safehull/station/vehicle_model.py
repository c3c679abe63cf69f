"""The simulated vehicle's body: safehull's rigid-body model (1) with its attitude loop,
stepped n plant steps at a time in compiled code with a held (R_d, thrust), resting on the
floor z = 0."""

from __future__ import annotations

import numba as nb

from safehull.plant.rigid_body import (
    attitude_control,
    ground_contact,
    step_rigid_rk4,
)


@nb.njit(cache=True)
def fly_steps(
    n,
    dt,
    attitude_every,
    x,
    v,
    R,
    omega,
    rotors,
    rotor_cmd,
    R_d,
    thrust,
    vp,
    gravity,
    drag,
    zeros,
    scratch,
    e_R,
):
    """n plant steps of dt of the rigid body (1) with a held (R_d, thrust), on the floor
    z = 0; returns whether it rests on the floor at the end."""
    resting = False
    for k in range(n):
        if k % attitude_every == 0:
            attitude_control(R, omega, R_d, thrust, vp, e_R, rotor_cmd)
        step_rigid_rk4(
            x, v, R, omega, rotors, rotor_cmd, vp, gravity, drag, zeros, zeros, zeros, dt, scratch
        )
        resting = ground_contact(x, v, R, omega)
    return resting
