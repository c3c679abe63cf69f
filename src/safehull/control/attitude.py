"""From the translational input u_i to a thrust and attitude command, (3)-(4).

The paper's controller designs on the translational model (2); a real vehicle needs a
collective thrust and a desired attitude R_d, which an attitude loop then tracks. This is
the map between the two, with the cases the paper leaves out: a vanishing thrust vector,
a desired body z axis parallel to the heading vector, and the vehicle's thrust and tilt
limits (each saturation is flagged so that it can be counted).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from safehull.geometry import cross3

THRUST_SATURATED = 1
TILT_SATURATED = 2
SINGULAR_THRUST = 4
SINGULAR_HEADING = 8

_EPS = 1e-9


@nb.njit(cache=True, inline="always")
def desired_attitude(u, mass, yaw, tilt_max, out_R):
    """Desired attitude R_d = [X_d Y_d Z_d] of (3)-(4) for the input u (m/s^2).

    f_id = m_i u_i, Z_d = f_id / ||f_id|| (3), X_c = [cos psi, sin psi, 0],
    Y_d = Z_d x X_c / ||Z_d x X_c||, X_d = Y_d x Z_d (4).

    Parameters
    ----------
    u : (3,) translational input of (2), m/s^2 (gravity compensation included)
    mass : float, kg
    yaw : float, desired yaw psi_d, rad
    tilt_max : float, largest angle between Z_d and the world z axis, rad (< pi/2)
    out_R : (3, 3) receives R_d (columns X_d, Y_d, Z_d)

    Returns
    -------
    int
        Flags: TILT_SATURATED if Z_d was tilted back to tilt_max, SINGULAR_THRUST if
        ||f_id|| vanished (Z_d = world z is used), SINGULAR_HEADING if Z_d was parallel to
        X_c (Y_d is then built from [-sin psi, cos psi, 0]).
    """
    flags = 0
    f0, f1, f2 = mass * u[0], mass * u[1], mass * u[2]
    norm = np.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
    if norm < _EPS * max(1.0, mass):
        z0, z1, z2 = 0.0, 0.0, 1.0
        flags |= SINGULAR_THRUST
    else:
        z0, z1, z2 = f0 / norm, f1 / norm, f2 / norm
    # Tilt limit: keep the horizontal direction, reduce the angle to the vertical.
    cos_max = np.cos(tilt_max)
    if z2 < cos_max:
        horizontal = np.sqrt(z0 * z0 + z1 * z1)
        if horizontal < _EPS:  # pointing straight down: no direction to keep
            h0, h1 = np.cos(yaw), np.sin(yaw)
        else:
            h0, h1 = z0 / horizontal, z1 / horizontal
        s = np.sin(tilt_max)
        z0, z1, z2 = s * h0, s * h1, cos_max
        flags |= TILT_SATURATED
    c0, c1 = np.cos(yaw), np.sin(yaw)
    y0, y1, y2 = cross3(z0, z1, z2, c0, c1, 0.0)
    ny = np.sqrt(y0 * y0 + y1 * y1 + y2 * y2)
    if ny < 1e-6:
        # Z_d parallel to X_c: take Y_c = [-sin psi, cos psi, 0] and X_d = Y_c x Z_d.
        flags |= SINGULAR_HEADING
        x0, x1, x2 = cross3(-c1, c0, 0.0, z0, z1, z2)
        nx = np.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
        x0, x1, x2 = x0 / nx, x1 / nx, x2 / nx
        y0, y1, y2 = cross3(z0, z1, z2, x0, x1, x2)
    else:
        y0, y1, y2 = y0 / ny, y1 / ny, y2 / ny
        x0, x1, x2 = cross3(y0, y1, y2, z0, z1, z2)
    out_R[0, 0], out_R[1, 0], out_R[2, 0] = x0, x1, x2
    out_R[0, 1], out_R[1, 1], out_R[2, 1] = y0, y1, y2
    out_R[0, 2], out_R[1, 2], out_R[2, 2] = z0, z1, z2
    return flags


@nb.njit(cache=True, inline="always")
def collective_thrust(u, mass, R, f_min, f_max):
    """Collective thrust f_i = m_i u_i . (R_i e_3), clipped to [f_min, f_max] (N).

    Projecting on the current body z axis (rather than ||m u||) is the usual choice of
    geometric controllers: while the attitude still turns, the thrust does not push along
    a wrong direction at full strength.

    Returns
    -------
    thrust : float, N
    saturated : bool
    """
    f = mass * (u[0] * R[0, 2] + u[1] * R[1, 2] + u[2] * R[2, 2])
    if f > f_max:
        return f_max, True
    if f < f_min:
        return f_min, True
    return f, False
