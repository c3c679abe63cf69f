"""Surfaces of the static obstacles for the views (figures, animation, report): one
parametrisation, so that every view draws the same sphere and cylinder."""

from __future__ import annotations

import numpy as np


def obstacle_surface(obstacle: dict, z_range: tuple[float, float], around: int = 24):
    """Grid (xs, ys, zs), each (around, K), of an obstacle's surface: a sphere (K = around
    // 2 rings) or a vertical cylinder over ``z_range`` (K = 2), in m.

    ``obstacle`` is the scenario's obstacle entry (kind, center, radius_m).
    """
    c, r = np.asarray(obstacle["center"], float), float(obstacle["radius_m"])
    u = np.linspace(0, 2 * np.pi, around)
    if obstacle.get("kind") == "sphere":
        v = np.linspace(0, np.pi, max(2, around // 2))
        xs = c[0] + r * np.outer(np.cos(u), np.sin(v))
        ys = c[1] + r * np.outer(np.sin(u), np.sin(v))
        return xs, ys, c[2] + r * np.outer(np.ones_like(u), np.cos(v))
    z = np.asarray(z_range, float)
    xs = c[0] + r * np.outer(np.cos(u), np.ones(2))
    ys = c[1] + r * np.outer(np.sin(u), np.ones(2))
    return xs, ys, np.outer(np.ones_like(u), z)
