"""Metrics of a run (names as in DESIGN.md, used in metrics.json, the CLI and sweeps).

The loop itself counts what needs every step (safety margins, collisions, input
violations, QP events); this module turns those counters and the logged series into
the metrics dictionary.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import nnls

from . import counters


def containment_error(x: np.ndarray, x_desired: np.ndarray) -> np.ndarray:
    """||x_i - x_id|| of (21), (T, N) in m."""
    return np.linalg.norm(x - x_desired, axis=-1)


def hull_distance(point: np.ndarray, vertices: np.ndarray) -> float:
    """Euclidean distance from ``point`` (3,) to the convex hull of ``vertices`` (M, 3).

    Solves min ||V^T lam - point|| over the simplex as a non-negative least-squares problem
    with the affine constraint sum(lam) = 1 as a heavily weighted extra row.
    """
    scale = 1.0 + float(np.abs(vertices).max())
    weight = 1e4 * scale
    matrix = np.vstack([vertices.T, weight * np.ones(vertices.shape[0])])
    target = np.concatenate([point, [weight]])
    lam, _ = nnls(matrix, target)
    lam /= lam.sum()
    return float(np.linalg.norm(vertices.T @ lam - point))


def hull_distances(points: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """Distances (K,) from points (K, 3) to the convex hulls of vertices (K, M, 3), m.

    In closed form for M <= 3 (a point, a segment, a triangle: the perpendicular distance
    when the point projects inside the triangle, else the nearest edge), vectorised; by
    :func:`hull_distance` (non-negative least squares) one by one for M > 3.
    """
    points = np.asarray(points, float)
    vertices = np.asarray(vertices, float)
    m = vertices.shape[1]
    if m == 1:
        return np.linalg.norm(points - vertices[:, 0], axis=-1)
    if m == 2:
        return _segment_distances(points, vertices[:, 0], vertices[:, 1])
    if m > 3:
        return np.array([hull_distance(p, v) for p, v in zip(points, vertices, strict=True)])
    a, b, c = vertices[:, 0], vertices[:, 1], vertices[:, 2]
    edges = np.minimum.reduce([_segment_distances(points, a, b), _segment_distances(points, b, c),
                               _segment_distances(points, c, a)])  # fmt: skip
    normal = np.cross(b - a, c - a)
    area2 = np.einsum("ki,ki->k", normal, normal)
    scale = np.maximum.reduce([np.einsum("ki,ki->k", e, e) for e in (b - a, c - a, c - b)])
    flat = area2 > 1e-24 * np.maximum(scale, 1e-300) ** 2  # not collinear
    out = edges.copy()
    if flat.any():
        n, p, a_, b_, c_ = normal[flat], points[flat], a[flat], b[flat], c[flat]
        # barycentric signs: the projection is inside when it is on the inner side of all
        inside = np.ones(len(p), dtype=bool)
        for u, v in ((a_, b_), (b_, c_), (c_, a_)):
            inside &= np.einsum("ki,ki->k", np.cross(v - u, p - u), n) >= 0.0
        plane = np.abs(np.einsum("ki,ki->k", p - a_, n)) / np.sqrt(area2[flat])
        out[np.nonzero(flat)[0][inside]] = plane[inside]
    return out


def distances_to_hull(points: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """Distances (K,) from points (K, 3) to the convex hull of one set of vertices (M, 3), m.

    Exact and vectorised for any M: points inside the polytope (on the inner side of every
    facet plane of Qhull's hull) are at 0; the others at the smallest distance to a
    boundary triangle (closed form, :func:`hull_distances` with M = 3). A flat set of
    leaders is its polygon (a fan of triangles), a collinear one its segment.
    """
    from scipy.spatial import ConvexHull, QhullError

    points = np.asarray(points, float)
    vertices = np.unique(np.asarray(vertices, float), axis=0)
    k = len(points)
    if len(vertices) <= 3:
        return hull_distances(points, np.broadcast_to(vertices, (k, *vertices.shape)))
    out = np.zeros(k)
    try:
        hull = ConvexHull(vertices)
    except QhullError:  # coplanar or collinear: the polygon (a fan) or the segment
        center = vertices.mean(axis=0)
        _, sv, vt = np.linalg.svd(vertices - center)
        if sv[1] <= 1e-9 * max(1.0, sv[0]):
            s = (vertices - center) @ vt[0]
            ends = vertices[[int(np.argmin(s)), int(np.argmax(s))]]
            return _segment_distances(points, np.broadcast_to(ends[0], points.shape),
                                      np.broadcast_to(ends[1], points.shape))  # fmt: skip
        plane = (vertices - center) @ vt[:2].T
        ring = vertices[ConvexHull(plane).vertices]
        triangles = np.stack([np.broadcast_to(ring[0], ring[1:-1].shape), ring[1:-1], ring[2:]],
                             axis=1)  # fmt: skip
        return _nearest_triangle(points, np.broadcast_to(triangles, (k, *triangles.shape)))
    scale = np.array([1.0 + float(np.abs(vertices).max())])
    _, which, d = _outside_hulls(points[None], vertices[hull.simplices][None],
                                 hull.equations[None], scale)  # fmt: skip
    out[which] = d
    return out


def _outside_hulls(points, triangles, planes, scale):
    """Points (G, N, 3) against G polytopes given by their boundary triangles (G, F, 3, 3),
    facet planes (G, F, 4) (Qhull's outward equations) and sizes (G,): the points outside
    (beyond a facet plane by more than 1e-12 of the size) as indices (g, n), with their
    distances to the boundary, m."""
    signed = np.einsum("gnk,gfk->gnf", points, planes[:, :, :3]) + planes[:, None, :, 3]
    g_out, n_out = np.nonzero(signed.max(axis=2) > 1e-12 * scale[:, None])
    return g_out, n_out, _nearest_triangle(points[g_out, n_out], triangles[g_out])


def _nearest_triangle(points, triangles) -> np.ndarray:
    """Distances (K,) from points (K, 3) to the nearest of their own triangles (K, F, 3, 3)."""
    k, f = triangles.shape[0], triangles.shape[1]
    if k == 0:
        return np.zeros(0)
    d = hull_distances(np.repeat(points, f, axis=0), triangles.reshape(k * f, 3, 3))
    return d.reshape(k, f).min(axis=1)


def _segment_distances(p, a, b) -> np.ndarray:
    d = b - a
    length2 = np.einsum("ki,ki->k", d, d)
    s = np.where(length2 > 0, np.einsum("ki,ki->k", p - a, d) / np.where(length2 > 0, length2, 1),
                 0.0)  # fmt: skip
    s = np.clip(s, 0.0, 1.0)
    return np.linalg.norm(p - (a + s[:, None] * d), axis=-1)


def settle_time(t: np.ndarray, error: np.ndarray, tolerance: float) -> float | None:
    """First time after which ``error`` (T,) stays within ``tolerance``; None if never."""
    above = np.nonzero(error > tolerance)[0]
    if above.size == 0:
        return 0.0
    if above[-1] == error.size - 1:
        return None
    return float(t[above[-1] + 1])


#: The logged series are reduced in time slices of about this many bytes per array, the
#: same slices whether they are in memory or in a file: a streamed run's metrics equal
#: the in-memory run's, and memory stays bounded.
SLICE_BYTES = 16 * 2**20


def time_slices(samples: int, n_followers: int) -> list[tuple[int, int]]:
    """Sample ranges [a, b) of about SLICE_BYTES of a (T, N, 3) float array each."""
    rows = max(1, SLICE_BYTES // max(1, 24 * n_followers))
    return [(a, min(samples, a + rows)) for a in range(0, samples, rows)]


def _series_metrics(scenario, series) -> dict:
    """Containment (6), (21), the hull distance, the observers (20), (34) and the filter's
    late activity from the logged series, slice by slice (:func:`time_slices`)."""
    cfg = scenario.config
    n = scenario.n_followers
    t = np.asarray(series["t"][:], dtype=float)
    samples = len(t)
    out: dict = {}
    tail = t >= t[-1] - 0.1 * (t[-1] - t[0]) if samples else np.zeros(0, bool)
    transient = (
        cfg.metrics.transient_s if cfg.metrics.transient_s is not None else scenario.fto_bound
    )
    after = np.nonzero(t >= transient)[0]
    pick = after[:: max(1, after.size // 2000)]
    late = t >= scenario.eso_settle_time
    settled = t >= scenario.fto_bound
    modified = series.get("qp_modified")

    tail_sq, tail_count, final_err = np.zeros(n), 0, None
    hull_max = 0.0
    fto_err = np.zeros(samples)
    eso_sq, eso_count, eso_max = 0.0, 0, -np.inf
    modified_sum, modified_count = 0, 0
    for a, b in time_slices(samples, n):
        x = np.asarray(series["x"][a:b], dtype=float)
        err = containment_error(x, np.asarray(series["x_desired"][a:b], dtype=float))
        rows = tail[a:b]
        tail_sq += np.sum(err[rows] ** 2, axis=0)
        tail_count += int(rows.sum())
        if b == samples:
            final_err = err[-1]
        here = pick[(pick >= a) & (pick < b)] - a
        if here.size:
            p = np.asarray(series["leader_p"][a:b], dtype=float)[here]  # (S, M, 3)
            hull_max = max(hull_max, _largest_hull_distance(x[here], p))
        fto_err[a:b] = np.linalg.norm(
            np.asarray(series["vhat_desired"][a:b]) - np.asarray(series["v_desired"][a:b]),
            axis=-1,
        ).max(axis=1, initial=0.0)
        rows = late[a:b]
        if rows.any():
            e = np.linalg.norm(np.asarray(series["delta_hat"][a:b])[rows]
                               - np.asarray(series["delta"][a:b])[rows], axis=-1)  # fmt: skip
            eso_sq += float(np.sum(e**2))
            eso_count += e.size
            eso_max = max(eso_max, float(e.max(initial=-np.inf)))
        if modified is not None:
            rows = settled[a:b]
            modified_sum += int(np.asarray(modified[a:b])[rows].sum())
            modified_count += int(rows.sum()) * n

    out["containment_error_final_m"] = [float(e) for e in final_err] if samples else []
    out["containment_error_final_max_m"] = float(final_err.max()) if samples else None
    rms_tail = np.sqrt(tail_sq / tail_count) if tail_count else np.full(n, np.nan)
    out["containment_error_rms_tail_m"] = [_finite(e) for e in rms_tail]
    out["containment_error_rms_tail_max_m"] = _finite(float(np.max(rms_tail)))
    out["transient_s"] = float(transient)
    out["hull_distance_max_m"] = hull_max if after.size else None
    out["fto_settle_time_s"] = settle_time(t, fto_err, cfg.observers.fto_settle_tolerance)
    out["fto_settle_tolerance"] = cfg.observers.fto_settle_tolerance
    out["fto_bound_s"] = scenario.fto_bound
    out["eso_settle_time_s"] = scenario.eso_settle_time
    out["eso_error_rms"] = _finite(float(np.sqrt(eso_sq / eso_count))) if eso_count else None
    out["eso_error_max_after_settle"] = _finite(eso_max) if eso_count else None
    out["eso_error_bound"] = scenario.eso_error_bound
    out["qp_modified_fraction_after_fto_bound"] = (
        modified_sum / modified_count if modified is not None and modified_count else None
    )
    return out


def _largest_hull_distance(x: np.ndarray, leaders: np.ndarray) -> float:
    """max over samples and followers of the distance from x (S, N, 3) to the hull of that
    sample's leaders (S, M, 3), m, vectorised over samples (a call per sample cost a 100 s
    paper run ~0.7 s of Python): for M <= 3 in closed form; for more, Qhull's facets per
    sample, then the inside test and the nearest boundary triangle for all samples with
    the same number of facets at once (as :func:`distances_to_hull`, which a flat or
    collinear set of leaders still takes)."""
    from scipy.spatial import ConvexHull, QhullError

    samples, n = x.shape[0], x.shape[1]
    if leaders.shape[1] <= 3:
        vertices = np.repeat(leaders, n, axis=0)  # (S N, M, 3), sample-major like x
        return float(hull_distances(x.reshape(samples * n, 3), vertices).max(initial=0.0))
    best = 0.0
    by_facets: dict[int, list] = {}
    for s in range(samples):
        vertices = leaders[s]  # Qhull leaves a repeated leader out by itself
        try:
            hull = ConvexHull(vertices)
        except (QhullError, ValueError):
            best = max(best, float(distances_to_hull(x[s], leaders[s]).max(initial=0.0)))
            continue
        scale = 1.0 + float(np.abs(vertices).max())
        by_facets.setdefault(len(hull.simplices), []).append(
            (s, vertices[hull.simplices], hull.equations, scale)
        )
    for facets, group in by_facets.items():
        # blocks of samples of about 2e6 (point, facet) pairs each: bounded memory
        step = max(1, 2_000_000 // max(1, n * facets))
        for b in range(0, len(group), step):
            part = group[b : b + step]
            _, _, d = _outside_hulls(x[[g[0] for g in part]], np.stack([g[1] for g in part]),
                                     np.stack([g[2] for g in part]),
                                     np.array([g[3] for g in part]))  # fmt: skip
            best = max(best, float(d.max(initial=0.0)))
    return best


def _finite(value: float) -> float | None:
    return None if value is None or not math.isfinite(value) else float(value)


def compute_metrics(scenario, run, series: dict[str, np.ndarray]) -> dict:
    """The metrics dictionary of a run (see :func:`_compute_metrics`)."""
    # A diverged run logs values up to overflow; their metrics are still computed.
    with np.errstate(over="ignore", invalid="ignore"):
        return _compute_metrics(scenario, run, series)


def _compute_metrics(scenario, run, series: dict[str, np.ndarray]) -> dict:
    """The metrics dictionary of a run.

    Parameters
    ----------
    scenario : Scenario
    run : engine.EngineRun
    series : mapping with at least t, x, x_desired, leader_p, vhat_desired, v_desired,
        delta, delta_hat (qp_modified optional): arrays, or h5py datasets of a streamed
        result (read in time slices, see :func:`_series_metrics`)
    """
    cfg = scenario.config
    c = run.state.recorder.counters
    t = np.asarray(series["t"][:], dtype=float)
    n = scenario.n_followers
    status = {
        counters.OK: "ok",
        counters.NONFINITE: "diverged",
        counters.INTERRUPTED: "interrupted",
    }
    out: dict = {"scenario": scenario.name, "status": status[run.code]}
    if run.code == counters.NONFINITE:
        out["diverged_at_s"] = float(c[counters.C_NONFINITE_T])
    elif run.code == counters.INTERRUPTED:
        out["interrupted_at_s"] = float(t[-1]) if len(t) else 0.0
    if scenario.unsafe_start:
        # Run with --allow-unsafe-start: Lemma 2.5's precondition does not hold.
        out["guarantee"] = "outside: unsafe start"
        out["unsafe_start"] = list(scenario.unsafe_start)

    # Safety (7).
    min_margin = _finite(c[counters.C_MIN_MARGIN])
    out["min_safety_margin_m"] = min_margin
    if c[counters.C_MIN_MARGIN_PAIR] >= 0 and min_margin is not None:
        i, j = divmod(int(c[counters.C_MIN_MARGIN_PAIR]), n)
        out["min_safety_margin_pair"] = [i + 1, j + 1]
        out["min_safety_margin_time_s"] = float(c[counters.C_MIN_MARGIN_T])
    # Walls and obstacles (control.barriers): the smallest clearance, when and who.
    k_barriers = len(scenario.barriers)
    for kind, slot, offset in (
        ("wall", counters.C_MIN_WALL, 0),
        ("obstacle", counters.C_MIN_OBSTACLE, len(cfg.safety.walls)),
    ):
        value = _finite(c[slot])
        out[f"min_{kind}_margin_m"] = value
        if value is not None and c[slot + 2] >= 0:
            who = int(c[slot + 2])
            out[f"min_{kind}_margin_follower"] = who // k_barriers + 1
            out[f"min_{kind}_margin_{kind}"] = who % k_barriers - offset + 1
            out[f"min_{kind}_margin_time_s"] = float(c[slot + 1])
    out["collision_steps"] = int(c[counters.C_COLLISION_STEPS])
    out["first_collision_time_s"] = (
        float(c[counters.C_FIRST_COLLISION_T]) if c[counters.C_FIRST_COLLISION_T] >= 0 else None
    )
    # The QP meets the box to ~1e-12 (its feasibility tolerance): not a violation.
    violation = float(c[counters.C_MAX_INPUT_VIOLATION])
    out["max_input_violation"] = violation if violation > 1e-9 * (1 + scenario.alpha.max()) else 0.0
    out["input_form"] = cfg.safety.input_form

    out.update(_series_metrics(scenario, series))

    # Filter.
    ticks = max(1.0, c[counters.C_FOLLOWER_TICKS])
    out["qp_modified_fraction"] = float(c[counters.C_QP_MODIFIED] / ticks)
    out["qp_modified_fraction_per_follower"] = [
        float(v / (ticks / n)) for v in run.state.recorder.qp_modified
    ]
    out["qp_infeasible_steps"] = int(c[counters.C_QP_INFEASIBLE] + c[counters.C_QP_FAILED])
    out["qp_failed_steps"] = int(c[counters.C_QP_FAILED])
    out["qp_fallback_steps"] = int(c[counters.C_QP_FALLBACK])
    out["sensing_overflow_ticks"] = int(c[counters.C_SENSING_OVERFLOW])
    out["sensing_speed_exceeded_ticks"] = int(c[counters.C_SENSING_SPEED])
    # The link model (safehull.comms): the oldest message used, reads past its history.
    out["message_age_max_s"] = float(c[counters.C_MESSAGE_AGE_MAX])
    out["stale_link_reads"] = int(c[counters.C_STALE_LINK_READS])
    out["qp_max_slack"] = float(c[counters.C_MAX_SLACK])
    late_fraction = out["qp_modified_fraction_after_fto_bound"]
    out["warnings"] = _warnings(cfg, late_fraction, out["stale_link_reads"])

    # Bounds and constants the run relied on.
    out["disturbance_bound"] = scenario.disturbance_model_bound
    out["disturbance_bound_used"] = scenario.disturbance_bound
    out["disturbance_rate_bound"] = scenario.disturbance_rate_bound
    out["leader_accel_max"] = scenario.leader_accel_max
    out["r_bar"] = cfg.leaders.r_bar

    # Rigid body: how often the vehicle's limits cut the command.
    out["plant"] = cfg.plant
    if scenario.vehicle is not None:
        ticks = max(1.0, c[counters.C_ATTITUDE_TICKS])
        out["thrust_saturated_fraction"] = float(c[counters.C_THRUST_SATURATED] / ticks)
        out["tilt_saturated_fraction"] = float(
            c[counters.C_TILT_SATURATED] / max(1.0, c[counters.C_FOLLOWER_TICKS])
        )
        out["max_tilt_deg"] = float(np.degrees(np.arccos(np.clip(c[counters.C_MIN_BODY_Z], -1, 1))))

    # Cost.
    simulated = run.steps_done * cfg.time.dt_s
    out["steps"] = int(run.steps_done)
    out["simulated_time_s"] = simulated
    out["wall_time_s"] = run.wall_time_s
    out["compile_time_s"] = run.compile_time_s
    out["realtime_factor"] = simulated / run.wall_time_s if run.wall_time_s > 0 else None
    nulls = sorted(_non_finite_keys(out))
    if nulls:
        # Strict JSON: such numbers are written as null, and the run says why.
        out["null_metrics"] = nulls
        out["status_reason"] = (
            "non-finite values (the run diverged or too few samples): "
            + ", ".join(nulls)
            + " are null"
        )
    return out


#: Above this share of filtered periods after the FTO's bound T2, the paper's sgn is
#: taken to drive the filter (erratum 9: 63 % for paper-ecbf, 31 % without the chattering).
SGN_CHATTER_WARNING = 0.2


def _warnings(cfg, late_modified_fraction: float | None, stale_reads: int = 0) -> list[str]:
    """Hints the run summary prints: what in the scenario degrades the result."""
    out = []
    if stale_reads:
        out.append(
            f"{stale_reads} reads of another follower found no message within comms.hold_s "
            f"= {cfg.comms.hold_s:g} s (plus the delay) and used the oldest kept: the held "
            "message was older than that; lengthen comms.hold_s"
        )
    if (
        cfg.safety.enabled
        and cfg.observers.fto_mode == "sgn"
        and late_modified_fraction is not None
        and late_modified_fraction > SGN_CHATTER_WARNING
    ):
        out.append(
            f"the filter changed the command on {100 * late_modified_fraction:.0f} % of the "
            "periods after the FTO's bound T2: the paper's sgn in (24) chatters in discrete "
            "time and the QP rectifies it into a standing repulsion (DESIGN erratum 9); "
            "observers.fto_mode = 'implicit' removes the chattering"
        )
    return out


def _non_finite_keys(metrics: dict) -> list[str]:
    bad = []
    for key, value in metrics.items():
        values = value if isinstance(value, list) else [value]
        if any(isinstance(v, float) and not math.isfinite(v) for v in values):
            bad.append(key)
    return bad
