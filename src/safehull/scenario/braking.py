"""The braking method's design checks and its safe start (``safety.method = "braking"``).

The braking barrier (B1) needs a positive deceleration beta (B3) for every follower and
every barrier, and, like the ECBF (Lemma 2.5), a start inside its safe set: h_B(0) >= 0,
i.e. every closing speed can still be braked to zero before the margin is gone. A start
that fails it is physically unsafe for the box, whatever the filter does afterwards.
"""

from __future__ import annotations

import numpy as np

from safehull.control.barriers import WALL
from safehull.control.braking import (
    pair_braking_barriers,
    pair_deceleration,
    static_braking_barrier,
    wall_deceleration,
)


def braking_problems(alpha, gravity, literal, metric, barriers, fraction, disturbance_bound,
                     n_walls) -> list[tuple[str, str]]:  # fmt: skip
    """Followers whose box cannot brake (beta <= 0, B3) against the others or a barrier."""
    out = []
    g = np.array([0.0, 0.0, -gravity])
    for i, a in enumerate(np.asarray(alpha, float)):
        beta = pair_deceleration(a, g, literal, metric, fraction, disturbance_bound)
        if beta <= 0.0:
            out.append(("safety.braking_fraction", (
                f"follower {i + 1}: braking_fraction * (alpha's reach in the downwash metric) "
                f"- disturbance_bound = {beta:.3g} m/s^2 <= 0: its box cannot brake against "
                "the disturbance (docs/safety-methods.md (B3)); raise alpha or "
                "braking_fraction, or lower disturbance_bound"
            )))  # fmt: skip
            break
        for b, row in enumerate(barriers):
            if int(row[0]) == WALL:
                beta = wall_deceleration(row[1:4], a, g, literal, fraction, disturbance_bound)
            else:
                beta = pair_deceleration(a, g, literal, row[8:11], fraction, disturbance_bound)
            if beta <= 0.0:
                what = f"wall {b + 1}" if b < n_walls else f"obstacle {b - n_walls + 1}"
                out.append(("safety.braking_fraction", (
                    f"follower {i + 1} cannot brake against {what}: beta = {beta:.3g} m/s^2 "
                    "<= 0 (B3); raise alpha or braking_fraction, or lower disturbance_bound"
                )))  # fmt: skip
                return out
    return out


def unsafe_braking_starts(positions, velocities, alpha, gravity, literal, metric,
                          safe_distance, barriers, fraction, disturbance_bound,
                          n_walls) -> list[tuple[str, str]]:  # fmt: skip
    """Pairs and barriers with h_B(0) < 0 (B1): inside, or closing faster than braking at
    beta can stop in the distance left. O(N log N + pairs near): only pairs closer than
    D_s + V^2 / (2 beta_min), V the largest closing speed in Lambda^-1 coordinates."""
    from scipy.spatial import cKDTree

    g = np.array([0.0, 0.0, -gravity])
    alpha = np.ascontiguousarray(alpha, dtype=float)
    x = np.ascontiguousarray(positions, dtype=float)
    v = np.ascontiguousarray(velocities, dtype=float)
    out: list[tuple[str, str]] = []
    scale = np.sqrt(metric)
    betas = np.array([pair_deceleration(a, g, literal, metric, fraction, disturbance_bound)
                      for a in alpha])  # fmt: skip
    closing = 2.0 * float(np.linalg.norm(v * scale, axis=1).max(initial=0.0))
    reach = safe_distance + closing**2 / (2.0 * 2.0 * betas.min(initial=np.inf))
    pairs = cKDTree(x * scale).query_pairs(reach * (1.0 + 1e-9) + 1e-12, output_type="ndarray")
    if len(pairs):
        i, j = np.ascontiguousarray(pairs[:, 0]), np.ascontiguousarray(pairs[:, 1])
        h = np.empty(len(i))
        pair_braking_barriers(x, v, i, j, alpha, g, literal, metric, safe_distance, fraction,
                              disturbance_bound, h)  # fmt: skip
        bad = np.nonzero(h < 0.0)[0]
        for k in bad[np.lexsort((j[bad], i[bad]))]:
            a, b = int(i[k]), int(j[k])
            d = float(np.linalg.norm(scale * (x[a] - x[b])))
            if d < safe_distance:
                out.append(("team.initial_position", (
                    f"followers {a + 1} and {b + 1} start inside the unsafe set: "
                    f"||Lambda^-1 x_ij|| = {d:.3f} m < D_s = {safe_distance} m"
                )))  # fmt: skip
                continue
            speed = -float(scale * (x[a] - x[b]) @ (scale * (v[a] - v[b]))) / d
            stop = float(np.sqrt(2.0 * (betas[a] + betas[b]) * (d - safe_distance)))
            out.append(("team.initial_velocity", (
                f"followers {a + 1} and {b + 1} start closing at {speed:.3g} m/s, faster than "
                f"braking at {betas[a] + betas[b]:.3g} m/s^2 can stop in the "
                f"{d - safe_distance:.3g} m left (at most {stop:.3g} m/s; h_B(0) = {h[k]:.3g}, "
                "docs/safety-methods.md (B1)): no command in the box can avoid the "
                "collision; start slower or farther apart"
            )))  # fmt: skip
    point, pv = np.zeros(3), np.zeros(3)
    for i in range(x.shape[0]):
        for b in range(barriers.shape[0]):
            h = static_braking_barrier(barriers[b], x[i], v[i], alpha[i], g, literal, fraction,
                                       disturbance_bound, point, pv)  # fmt: skip
            if h >= 0.0:
                continue
            what = f"wall {b + 1}" if b < n_walls else f"obstacle {b - n_walls + 1}"
            if not np.isfinite(h):
                out.append(("team.initial_position", f"follower {i + 1} starts inside {what}"))
            else:
                out.append(("team.initial_velocity", (
                    f"follower {i + 1} starts closing on {what} faster than its box can brake "
                    f"(h_B(0) = {h:.3g} m/s < 0, docs/safety-methods.md (B1))"
                )))  # fmt: skip
            if len(out) > 100:  # bounded: the message shows at most a few dozen anyway
                return out
    return out
