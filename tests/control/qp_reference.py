"""Hostile instances of the safety QP (62) and an independent judge of an answer.

Shared by ``tests/control/test_qp.py`` (tens of thousands of instances per run) and
``benchmarks/qp_property.py`` (10^6 and more). The judge does not trust the solver under
test: it recomputes the minimal violation with HiGHS (an LP), the projection with daqp,
and the KKT conditions with a non-negative least-squares fit of the multipliers.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linprog, nnls

KINDS = (
    "plain",
    "feasible",
    "parallel",
    "opposite",
    "redundant",
    "vertex",
    "near-parallel",
    "near-antiparallel",
    "thin-slab",
    "zero-rows",
    "duplicated",
    "box-aligned",
    "wedge",
    "line-of-three",
)


def random_instance(rng: np.random.Generator, kind: str, max_rows: int = 12):
    """One instance ``(G, h, lo, hi, y0)`` of the given kind, at a random scale 1e-8..1e8."""
    m = int(rng.integers(1, max_rows + 1))
    G = rng.normal(size=(m, 3))
    h = rng.normal(size=m) * rng.uniform(0.1, 4.0)
    lo = -rng.uniform(0.3, 6.0, 3)
    hi = rng.uniform(0.3, 6.0, 3)
    y0 = rng.normal(size=3) * rng.uniform(0.5, 10.0)
    if kind == "feasible":
        point = rng.uniform(lo, hi)
        h = np.maximum(h, G @ point + rng.uniform(0.0, 1e-2))
    elif kind == "parallel" and m >= 3:
        G[1] = G[0] * rng.uniform(0.1, 10.0)
        G[2] = G[0]
        h[2] = h[0] + rng.uniform(-1, 1)
    elif kind == "opposite" and m >= 2:
        G[1] = -G[0] * rng.uniform(0.5, 2.0)
    elif kind == "redundant" and m >= 3:
        G[1], h[1] = G[0], h[0]
        G[2], h[2] = 2.0 * G[0], 2.0 * h[0] + 1.0
    elif kind == "vertex":
        point = rng.uniform(lo, hi)
        h[:] = G @ point
    elif kind == "near-parallel" and m >= 2:
        G[1] = G[0] + 10.0 ** rng.uniform(-12, -4) * rng.normal(size=3)
        h[1] = h[0] + 10.0 ** rng.uniform(-12, -2) * rng.normal()
    elif kind == "near-antiparallel" and m >= 2:
        # The failure: a row and its near-opposite, a thin or empty slab.
        G[1] = -G[0] + 10.0 ** rng.uniform(-9, -3) * rng.normal(size=3)
        h[1] = -h[0] + rng.normal() * 10.0 ** rng.uniform(-6, 0)
    elif kind == "thin-slab" and m >= 2:
        n = G[0] / np.linalg.norm(G[0])
        G[0] = n
        G[1] = -n + 10.0 ** rng.uniform(-10, -4) * rng.normal(size=3)
        centre = n @ rng.uniform(lo, hi)
        width = 10.0 ** rng.uniform(-10, -2) * rng.choice([1.0, -1.0])
        h[0] = centre + width
        h[1] = -centre
    elif kind == "zero-rows":
        zero = rng.random(m) < 0.4
        G[zero] = 0.0
        h[zero] = np.abs(h[zero]) * rng.choice([1.0, -1.0, 0.0], size=int(zero.sum()))
    elif kind == "duplicated":
        k = int(rng.integers(0, m))
        G[:] = G[k]
        h[:] = h[k] + rng.choice([0.0, 1e-13, 1e-9], size=m)
    elif kind == "box-aligned" and m >= 2:
        G[0] = [1.0, 0.0, 0.0]
        h[0] = hi[0]
        G[1] = [0.0, -1.0, 0.0]
        h[1] = -lo[1] + rng.choice([0.0, 1.0, -1e-9])
    elif kind == "wedge" and m >= 2:
        # Two planes through one line at a tiny angle; y0 outside both.
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        e = np.cross(n, rng.normal(size=3))
        e /= np.linalg.norm(e)
        angle = 10.0 ** rng.uniform(-8, -2)
        G[0], G[1] = n, np.cos(angle) * n + np.sin(angle) * e
        point = rng.uniform(lo, hi) * 0.5
        h[0], h[1] = G[0] @ point, G[1] @ point
        y0 = point + rng.uniform(0.1, 3.0) * (n + rng.normal(size=3) * 0.1)
    elif kind == "line-of-three" and m >= 2:
        # The middle follower of three in a line, a micrometre off the line (the issue).
        off = 10.0 ** rng.uniform(-7, -4)
        G[0] = [1.0, 0.0, 0.0]
        G[1] = [-1.0, off, 0.0]
        h[0] = rng.uniform(0.5, 2.0)
        h[1] = -h[0] - rng.uniform(-0.01, 0.05)
        y0 = rng.uniform(-10, 10, 3)
    row_scale = 10.0 ** rng.uniform(-3, 3, size=m)  # the same half-spaces, other norms
    G *= row_scale[:, None]
    h *= row_scale
    scale = 10.0 ** rng.uniform(-8, 8)
    return G, h * scale, lo * scale, hi * scale, y0 * scale


def unit_rows(G, h):
    norms = np.linalg.norm(G, axis=1)
    inv = np.where(norms > 0, 1.0 / np.where(norms > 0, norms, 1.0), 1.0)
    return G * inv[:, None], h * inv


def lp_min_violation(G, h, lo, hi) -> float:
    """HiGHS: min over the box of max_c (g_c . y - h_c) with unit normals (may be < 0)."""
    g, b = unit_rows(G, h)
    scale = max(np.abs(lo).max(), np.abs(hi).max())
    m = g.shape[0]
    tight = {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10}
    # Near-degenerate LPs sometimes end in HiGHS's "unknown" status: try its other methods.
    for method, options in (("highs", tight), ("highs-ds", tight), ("highs-ipm", {})):
        lp = linprog(
            np.r_[0.0, 0.0, 0.0, 1.0],
            A_ub=np.hstack([g, -np.ones((m, 1))]),
            b_ub=b / scale,
            bounds=[*zip(lo / scale, hi / scale, strict=True), (None, None)],
            method=method,
            options=options,
        )
        if lp.status == 0:
            break
    assert lp.status == 0, lp.message
    return float(lp.x[3]) * scale


def daqp_projection(g, b, lo, hi, y0):
    """daqp's projection of y0 onto {g y <= b} x box, or None if it reports no solution."""
    import daqp

    scale = max(np.abs(lo).max(), np.abs(hi).max(), np.abs(y0).max())
    A = np.ascontiguousarray(g, dtype=float)
    bu = np.concatenate([hi, b]) / scale
    bl = np.concatenate([lo, np.full(len(b), -1e30)]) / scale
    x, _, flag, _ = daqp.solve(
        np.eye(3), -y0 / scale, A, bu, bl, np.zeros(3 + len(b), dtype=np.intc), primal_tol=1e-12
    )
    return None if flag < 1 else np.asarray(x) * scale


def kkt_residual(g, b, lo, hi, y0, y, active_tol) -> tuple[float, float]:
    """Smallest ||y0 - y - sum lambda_c a_c|| over lambda >= 0 on the constraints within
    ``active_tol`` of being tight (a_c the unit rows and the box faces), and sum lambda.

    On nearly opposite tight rows the multipliers are huge (1e17 for normals 1e-10 from
    opposite) and the residual's round-off grows with them: a backward-stable answer has
    a residual of order eps * sum lambda, the exact KKT point of rows perturbed by eps.
    """
    A = np.vstack([g, np.eye(3), -np.eye(3)])
    rhs = np.concatenate([b, hi, -lo])
    tight = A @ y - rhs >= -active_tol
    if not tight.any():
        return float(np.linalg.norm(y0 - y)), 0.0
    lam, res = nnls(A[tight].T, y0 - y)
    return float(res), float(lam.sum())


def judge(G, h, lo, hi, y0, status, slack, y, optimal=0, relaxed=1) -> str | None:
    """None if the answer is right, else why not. Tolerances are relative to the scale S."""
    S = max(np.abs(lo).max(), np.abs(hi).max(), np.abs(y0).max())
    if not np.all(np.isfinite(y)):
        return "non-finite command"
    if np.any(y < lo) or np.any(y > hi):
        return f"outside the box by {max((lo - y).max(), (y - hi).max()):.3g}"
    g, b = unit_rows(G, h)
    s_lp = lp_min_violation(G, h, lo, hi)
    violation = float((g @ y - b).max(initial=-np.inf))
    if s_lp > 1e-8 * S:
        if status != relaxed:
            return f"status {status} on an infeasible problem (s* = {s_lp:.3g}, S = {S:.3g})"
        if abs(slack - s_lp) > 1e-7 * S:
            return f"slack {slack:.12g} against the LP's s* = {s_lp:.12g} (S = {S:.3g})"
        if violation > slack + 1e-9 * S:
            return f"a row violated by {violation:.3g} > slack {slack:.3g}"
        shift = slack
    else:
        if status == relaxed and slack > 1e-8 * S:
            return f"RELAXED (slack {slack:.3g}) on a feasible problem (s* = {s_lp:.3g})"
        if status == optimal and violation > 1e-9 * S:
            return f"OPTIMAL with a row violated by {violation:.3g} (S = {S:.3g})"
        shift = max(slack, 0.0)
    kkt, lam_sum = kkt_residual(g, b + shift, lo, hi, y0, y, 1e-9 * S)
    if kkt <= 1e-7 * S + 1e-13 * lam_sum:
        return None
    ref = daqp_projection(g, b + shift + 1e-12 * S, lo, hi, y0)
    if ref is not None and np.abs(ref - y).max() <= 1e-6 * S:
        return None
    # Ill-conditioned (nearly opposite rows, multipliers ~1e20): the exact projection in
    # 60-digit arithmetic, of the data and of the data moved by 1e-13 S (backward error).
    for perturbation in (0.0, 1e-13, -1e-13):
        exact = exact_projection(g, b + shift + perturbation * S, lo, hi, y0)
        if exact is not None and np.abs(exact - y).max() <= 1e-6 * S:
            return None
    return f"not optimal: KKT residual {kkt:.3g}, daqp {ref}, exact {exact} vs {y} (S = {S:.3g})"


def exact_projection(g, b, lo, hi, y0, digits: int = 60):
    """The projection by enumeration of active sets (Caratheodory) in mpmath arithmetic."""
    import itertools

    import mpmath as mp

    with mp.workdps(digits):
        A = [[mp.mpf(float(v)) for v in row] for row in np.vstack([g, np.eye(3), -np.eye(3)])]
        rhs = [mp.mpf(float(v)) for v in np.concatenate([b, hi, -lo])]
        Y0 = mp.matrix([mp.mpf(float(v)) for v in y0])
        tol = mp.mpf(10) ** (10 - digits) * max(1.0, float(np.abs(y0).max()))
        best = None
        for size in range(4):
            for sub in itertools.combinations(range(len(A)), size):
                if size:
                    N = mp.matrix([A[i] for i in sub])
                    gram = N * N.T
                    if abs(mp.det(gram)) < mp.mpf(10) ** (20 - digits):
                        continue
                    lam = mp.lu_solve(gram, N * Y0 - mp.matrix([rhs[i] for i in sub]))
                    y = Y0 - N.T * lam
                else:
                    y = Y0
                if all(
                    sum(A[c][k] * y[k] for k in range(3)) - rhs[c] <= tol for c in range(len(A))
                ):
                    d = mp.norm(y - Y0)
                    if best is None or d < best[0]:
                        best = (d, y)
        return None if best is None else np.array([float(v) for v in best[1]])
