"""Metrics of a run (names as in docs/design.md, used in metrics.json, the CLI and sweeps).

The loop itself counts what needs every step (safety margins, collisions, input
violations, QP events); this module turns those counters and the logged series into
the metrics dictionary.
"""

from __future__ import annotations

import math

import numpy as np

from safehull.control.braking import BRAKING
from safehull.metrics.deadlock import deadlock_metrics, unreachable_goals
from safehull.metrics.hull import containment_error, largest_hull_distance
from safehull.metrics.infeasibility import infeasibility_metrics
from safehull.metrics.safety import apply_safety_status
from safehull.sim import counters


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
    n = scenario.n_followers
    t = np.asarray(series["t"][:], dtype=float)
    samples = len(t)
    out: dict = {}
    tail = t >= t[-1] - 0.1 * (t[-1] - t[0]) if samples else np.zeros(0, bool)
    transient = scenario.transient if scenario.transient is not None else scenario.fto_bound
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
            hull_max = max(hull_max, largest_hull_distance(x[here], p))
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
    out["fto_settle_time_s"] = settle_time(t, fto_err, scenario.fto_settle_tolerance)
    out["fto_settle_tolerance"] = scenario.fto_settle_tolerance
    out["fto_bound_s"] = scenario.fto_bound
    out["eso_settle_time_s"] = scenario.eso_settle_time
    out["eso_error_rms"] = _finite(float(np.sqrt(eso_sq / eso_count))) if eso_count else None
    out["eso_error_max_after_settle"] = _finite(eso_max) if eso_count else None
    out["eso_error_bound"] = scenario.eso_error_bound
    out["qp_modified_fraction_after_fto_bound"] = (
        modified_sum / modified_count if modified is not None and modified_count else None
    )
    return out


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
    run : safehull.sim.state.EngineRun
    series : mapping with at least t, x, x_desired, leader_p, vhat_desired, v_desired,
        delta, delta_hat (qp_modified optional): arrays, or h5py datasets of a streamed
        result (read in time slices, see :func:`_series_metrics`)
    """
    c = run.state.recorder.counters
    t = np.asarray(series["t"][:], dtype=float)
    n = scenario.n_followers
    status = {
        counters.OK: "ok",
        counters.NONFINITE: "diverged",
        counters.INTERRUPTED: "interrupted",
    }
    out: dict = {"scenario": scenario.name, "status": status[run.code],
                 "safety_method": scenario.safety_method}  # fmt: skip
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
    for kind, slot, first, offset in (
        ("wall", counters.C_MIN_WALL, counters.C_FIRST_WALL_BREACH_T, 0),
        ("obstacle", counters.C_MIN_OBSTACLE, counters.C_FIRST_OBSTACLE_BREACH_T,
         scenario.n_walls),
    ):  # fmt: skip
        value = _finite(c[slot])
        out[f"min_{kind}_margin_m"] = value
        if value is not None and c[slot + 2] >= 0:
            who = int(c[slot + 2])
            out[f"min_{kind}_margin_follower"] = who // k_barriers + 1
            out[f"min_{kind}_margin_{kind}"] = who % k_barriers - offset + 1
            out[f"min_{kind}_margin_time_s"] = float(c[slot + 1])
        out[f"first_{kind}_breach_time_s"] = float(c[first]) if c[first] >= 0.0 else None
    out["collision_steps"] = int(c[counters.C_COLLISION_STEPS])
    out["first_collision_time_s"] = (
        float(c[counters.C_FIRST_COLLISION_T]) if c[counters.C_FIRST_COLLISION_T] >= 0 else None
    )
    # The QP meets the box to ~1e-12 (its feasibility tolerance): not a violation.
    violation = float(c[counters.C_MAX_INPUT_VIOLATION])
    out["max_input_violation"] = violation if violation > 1e-9 * (1 + scenario.alpha.max()) else 0.0
    out["input_form"] = scenario.input_form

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
    # The link model (safehull.sim.comms): the oldest message used, reads past its history.
    out["message_age_max_s"] = float(c[counters.C_MESSAGE_AGE_MAX])
    out["stale_link_reads"] = int(c[counters.C_STALE_LINK_READS])
    out["qp_max_slack"] = float(c[counters.C_MAX_SLACK])
    out.update(infeasibility_metrics(run.state.recorder, scenario.n_walls, scenario.control_dt))
    late_fraction = out["qp_modified_fraction_after_fto_bound"]
    out["stale_rows"] = scenario.stale_rows
    out["warnings"] = _warnings(scenario, late_fraction, out["stale_link_reads"],
                                out["message_age_max_s"])  # fmt: skip

    # Bounds and constants the run relied on.
    out["disturbance_bound"] = scenario.disturbance_model_bound
    out["disturbance_bound_used"] = scenario.disturbance_bound
    out["disturbance_rate_bound"] = scenario.disturbance_rate_bound
    out["leader_accel_max"] = scenario.leader_accel_max
    out["r_bar"] = scenario.r_bar

    # Rigid body: how often the vehicle's limits cut the command.
    out["plant"] = scenario.plant
    if scenario.vehicle is not None:
        ticks = max(1.0, c[counters.C_ATTITUDE_TICKS])
        out["thrust_saturated_fraction"] = float(c[counters.C_THRUST_SATURATED] / ticks)
        out["tilt_saturated_fraction"] = float(
            c[counters.C_TILT_SATURATED] / max(1.0, c[counters.C_FOLLOWER_TICKS])
        )
        out["max_tilt_deg"] = float(np.degrees(np.arccos(np.clip(c[counters.C_MIN_BODY_Z], -1, 1))))

    # Cost.
    simulated = run.steps_done * scenario.dt
    out["steps"] = int(run.steps_done)
    out["simulated_time_s"] = simulated
    out["wall_time_s"] = run.wall_time_s
    out["compile_time_s"] = run.compile_time_s
    out["realtime_factor"] = simulated / run.wall_time_s if run.wall_time_s > 0 else None
    # What a filter costs beside another on the same run (a mean: the compiled loop keeps
    # no per-tick clock; the plant's and observers' share is the same for every method).
    periods = run.steps_done // scenario.control_every + 1 if run.steps_done else 0
    out["time_per_follower_period_us"] = (
        1e6 * run.wall_time_s / (periods * scenario.n_followers) if periods else None
    )
    out.update(deadlock_metrics(run.state.controller.escape))
    stalled = [i - 1 for i in out["stalled_at_end"]]
    unreachable = []
    if stalled and len(series["t"]):
        design = scenario.controller
        kept = design.safe_distance + (design.braking_buffer if design.method == BRAKING else 0.0)
        speed = np.linalg.norm(np.asarray(series["v"][-1], float), axis=1)
        unreachable = unreachable_goals(
            stalled, np.asarray(series["x"][-1], float), np.asarray(series["x_desired"][-1], float),
            scenario.barriers, scenario.metric, kept, resting=speed < design.deadlock_speed,
        )  # fmt: skip
    # Stalled at the end because the goal itself is out of reach (the scenario's doing), and
    # the deadlocks the filter left.
    out["unreachable_goal_at_end"] = [i + 1 for i in unreachable]
    out["deadlocked_at_end"] = [i + 1 for i in stalled if i not in unreachable]
    out["deadlocks_left"] = len(out["deadlocked_at_end"])  # a scalar for a sweep's table
    apply_safety_status(out, scenario.allow_unsafe)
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


def _warnings(scenario, late_modified_fraction: float | None, stale_reads: int = 0,
              oldest_message_s: float = 0.0) -> list[str]:  # fmt: skip
    """Hints the run summary prints: what in the scenario degrades the result."""
    out = []
    if scenario.safety_enabled and oldest_message_s > 0.0 and scenario.stale_rows != "robust":
        out.append(
            f"the safety rows read messages up to {oldest_message_s:.3g} s old "
            f"({scenario.stale_rows}): Lemma 2.5 assumes the neighbours' states now; "
            "comms.stale_rows = 'robust' keeps the guarantee (conservative: "
            'docs/safety-methods.md, "Stale messages")'
        )
    if stale_reads:
        out.append(
            f"{stale_reads} reads of another follower found no message within comms.hold_s "
            f"= {scenario.links.hold:g} s (plus the delay) and used the oldest kept: the held "
            "message was older than that; lengthen comms.hold_s"
        )
    if (
        scenario.safety_enabled
        and scenario.fto_mode == "sgn"
        and late_modified_fraction is not None
        and late_modified_fraction > SGN_CHATTER_WARNING
    ):
        out.append(
            f"the filter changed the command on {100 * late_modified_fraction:.0f} % of the "
            "periods after the FTO's bound T2: the paper's sgn in (24) chatters in discrete "
            "time and the QP rectifies it into a standing repulsion (docs/design.md, erratum 9); "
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
