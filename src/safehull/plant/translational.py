"""Translational quadrotor model (2), one follower, stateless steps.

    x' = v,   v' = u + g_bar + rho v + Delta(t)

with u held constant over the step (zero-order hold from the controller).
"""

from __future__ import annotations

import numba as nb

RK4 = 0
EULER = 1


@nb.njit(cache=True, inline="always")
def _accel(u, gravity, drag, v, delta, k):
    return u[k] + gravity[k] + drag[k] * v[k] + delta[k]


@nb.njit(cache=True, inline="always")
def step_rk4(x, v, u, gravity, drag, delta0, delta_mid, delta1, dt):
    """Advance (x, v) in place by one classical Runge-Kutta step of (2).

    Parameters
    ----------
    x, v : (3,) position (m) and velocity (m/s), updated in place
    u : (3,) commanded acceleration input, m/s^2, held over the step
    gravity : (3,) g_bar = [0, 0, -g], m/s^2
    drag : (3,) diagonal of rho_i, 1/s
    delta0, delta_mid, delta1 : (3,) Delta_i at t, t + dt/2 and t + dt, m/s^2
    dt : float, s
    """
    h = dt
    for k in range(3):
        vk = v[k]
        a1 = _accel(u, gravity, drag, v, delta0, k)
        v2 = vk + 0.5 * h * a1
        a2 = u[k] + gravity[k] + drag[k] * v2 + delta_mid[k]
        v3 = vk + 0.5 * h * a2
        a3 = u[k] + gravity[k] + drag[k] * v3 + delta_mid[k]
        v4 = vk + h * a3
        a4 = u[k] + gravity[k] + drag[k] * v4 + delta1[k]
        x[k] += h / 6.0 * (vk + 2.0 * v2 + 2.0 * v3 + v4)
        v[k] = vk + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)


@nb.njit(cache=True, inline="always")
def step_euler(x, v, u, gravity, drag, delta0, dt):
    """Advance (x, v) in place by one forward-Euler step of (2) (arguments as step_rk4)."""
    for k in range(3):
        a = _accel(u, gravity, drag, v, delta0, k)
        x[k] += dt * v[k]
        v[k] += dt * a
