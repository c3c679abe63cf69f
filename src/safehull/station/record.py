"""The record of a flight: its per-tick log, its metrics (named as a simulation's where
they mean the same), and the flight as a :class:`~safehull.results.result.Result`, so that
``safehull compare`` overlays a flight and a simulation."""

from __future__ import annotations

import io
import json
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from safehull.leaders import evaluate_leaders
from safehull.metrics.infeasibility import LISTED_EVENTS
from safehull.metrics.margins import nearest_margins
from safehull.metrics.safety import apply_safety_status

#: The log's status of a follower whose vehicle is lost (its law's output is not sent).
NOT_FLOWN = -1


@dataclass
class FlightLog:
    """One row per mission tick (and the events)."""

    events: list = field(default_factory=list)  # (t, follower or None, text)
    t: list = field(default_factory=list)  # mission time, s
    dt: list = field(default_factory=list)  # measured tick length, s
    compute: list = field(default_factory=list)  # the tick's computation, s
    x: list = field(default_factory=list)  # (N, 3) measured
    v: list = field(default_factory=list)
    u: list = field(default_factory=list)  # (N, 3) commands
    u_nominal: list = field(default_factory=list)
    delta_hat: list = field(default_factory=list)
    vhat: list = field(default_factory=list)
    modified: list = field(default_factory=list)  # (N,)
    status: list = field(default_factory=list)  # (N,) QP status; NOT_FLOWN when lost
    state_age: list = field(default_factory=list)  # (N,) age of the state each tick used, s
    round_trip: list = field(default_factory=list)  # TIMESYNC round trips, ns
    #: each setpoint's age at its vehicle (s), as the vehicles report it (NAMED_VALUE_FLOAT
    #: SP_AGE, from the stamps of the setpoints they received)
    setpoint_age: list = field(default_factory=list)
    #: follower (1-based) -> setpoints its vehicle refused as too old (SP_STALE)
    setpoints_stale: dict = field(default_factory=dict)


@dataclass
class FlightRecord:
    """A flight as plain data: what the metrics and the Result are made from (a station's,
    or the merge of the follower processes' logs)."""

    scenario: object  # the Scenario flown
    rate_hz: float
    log: FlightLog
    lost: list  # (N,) bool: the vehicle was given up
    jumps: list  # (N,) int: position jumps refused
    abort_reason: str | None = None
    signal: int | None = None
    extra_metrics: dict | None = None
    #: infeasible_periods, infeasible_events, infeasible_events_unlisted (a simulation's
    #: names, safehull.metrics.infeasibility)
    infeasibility: dict | None = None

    @property
    def n(self) -> int:
        return self.scenario.n_followers

    @property
    def gravity(self) -> np.ndarray:
        return np.array([0.0, 0.0, -self.scenario.gravity])


def _series(log, name: str, shape: tuple) -> np.ndarray:
    values = getattr(log, name)
    return np.array(values, dtype=float).reshape((len(values), *shape))


def _median_p99(sample: np.ndarray) -> tuple[float | None, float | None]:
    """Median and 99th percentile of a sample (None, None if it is empty)."""
    if not sample.size:
        return None, None
    return float(np.median(sample)), float(np.percentile(sample, 99))


def flight_summary(record: FlightRecord, reference=None) -> dict:
    """A station's flight metrics (the names of a simulation's where they mean the same),
    with how far it went from ``reference`` (a simulated Result) if given."""
    sc = record.scenario
    n = record.n
    t = np.array(record.log.t, dtype=float)
    x = _series(record.log, "x", (n, 3))
    u = _series(record.log, "u", (n, 3))
    status = np.array(record.log.status, dtype=np.int64).reshape(len(t), n)
    flown = status != NOT_FLOWN
    margin, nearest = nearest_margins(x, sc.metric, float(sc.safe_distance))
    out = {
        "scenario": sc.name,
        "status": "aborted" if record.abort_reason else "ok",
        "abort_reason": record.abort_reason,
        "signal": record.signal,
        "plant": "flight",
        "ticks": len(t),
        "rate_hz": record.rate_hz,
    }
    dts = np.array(record.log.dt) if record.log.dt else np.zeros(1)
    compute = np.array(record.log.compute) if record.log.compute else np.zeros(1)
    period = 1.0 / record.rate_hz
    out["tick_dt_median_s"] = float(np.median(dts))
    out["tick_dt_p99_s"] = float(np.percentile(dts, 99))
    out["tick_dt_max_s"] = float(dts.max())
    out["tick_jitter_p99_s"] = float(np.percentile(np.abs(dts - period), 99))
    out["deadline_misses"] = int((dts > 1.5 * period).sum())
    out["tick_compute_median_s"] = float(np.median(compute))
    out["tick_compute_p99_s"] = float(np.percentile(compute, 99))
    rtt = np.array(record.log.round_trip, dtype=float) * 1e-9
    out["link_round_trip_median_s"], out["link_round_trip_p99_s"] = _median_p99(rtt)
    sp_age = np.array(record.log.setpoint_age, dtype=float)
    out["setpoint_age_median_s"], out["setpoint_age_p99_s"] = _median_p99(sp_age)
    out["setpoints_refused_stale"] = int(sum(record.log.setpoints_stale.values()))
    age = np.array(record.log.state_age, dtype=float).reshape(-1)
    out["state_age_median_s"], out["state_age_p99_s"] = _median_p99(age[np.isfinite(age)])
    finite = np.isfinite(margin)
    if finite.any():
        s, i = np.unravel_index(np.argmin(np.where(finite, margin, np.inf)), margin.shape)
        out["min_safety_margin_m"] = float(margin[s, i])
        out["min_safety_margin_pair"] = sorted([int(i) + 1, int(nearest[s, i]) + 1])
        out["min_safety_margin_time_s"] = float(t[s])
    else:
        out["min_safety_margin_m"] = None
    out["collision_steps"] = int((np.where(finite, margin, np.inf) < 0).any(axis=1).sum())
    gravity = record.gravity if sc.input_form == "acceleration" else 0.0
    excess = np.abs(u + gravity).max(axis=2) - sc.alpha[None, :]
    out["max_input_violation"] = float(max(0.0, np.where(flown, excess, -np.inf).max(initial=0.0)))
    out["qp_infeasible_steps"] = int((status > 0).sum())
    if record.infeasibility is not None:
        out.update(record.infeasibility)
    ticks = max(1, int(flown.sum()))
    modified = np.array(record.log.modified, dtype=bool).reshape(len(t), n)
    out["qp_modified_fraction"] = float((modified & flown).sum() / ticks)
    if len(t):
        p, _, _ = evaluate_leaders(sc.maneuver, t)
        x_d = np.einsum("nm,tmk->tnk", sc.graph.weights, p)
        error = np.linalg.norm(x - x_d, axis=-1)
        out["containment_error_final_max_m"] = float(error[-1][flown[-1]].max(initial=0.0))
    out["lost_followers"] = [i + 1 for i, lost in enumerate(record.lost) if lost]
    out["position_jumps_refused"] = int(sum(record.jumps))
    if reference is not None and len(t):
        ref_x = np.stack(
            [
                np.stack(
                    [np.interp(t, reference["t"], reference["x"][:, i, k]) for k in range(3)],
                    axis=-1,
                )
                for i in range(n)
            ],
            axis=1,
        )
        gap = np.linalg.norm(x - ref_x, axis=-1)[flown]
        out["simulation_difference_max_m"] = float(gap.max(initial=0.0))
        out["simulation_difference_rms_m"] = float(np.sqrt(np.mean(gap**2))) if gap.size else 0.0
    out.update(record.extra_metrics or {"architecture": "central"})
    out["events"] = [list(e) for e in record.log.events]
    apply_safety_status(out, record.scenario.allow_unsafe)
    return out


def flight_result(record: FlightRecord, reference=None):
    """The flight as a :class:`~safehull.results.result.Result` (result.h5 like a simulation's,
    the same datasets by :func:`safehull.run.team_arrays`, so ``safehull compare`` overlays a
    flight and a simulation)."""
    from safehull.results.result import Result
    from safehull.run import scenario_params, team_arrays

    sc, n, log = record.scenario, record.n, record.log
    t = np.array(log.t, dtype=float)
    x = _series(log, "x", (n, 3))
    margin, nearest = nearest_margins(x, sc.metric, float(sc.safe_distance))
    status = np.array(log.status, dtype=np.int64).reshape(len(t), n)
    series = SimpleNamespace(
        t=t, x=x, v=_series(log, "v", (n, 3)), u=_series(log, "u", (n, 3)),
        u_nominal=_series(log, "u_nominal", (n, 3)), delta_hat=_series(log, "delta_hat", (n, 3)),
        vhat=_series(log, "vhat", (n, 3)), pair_margin=margin, nearest_follower=nearest,
        modified=np.array(log.modified, dtype=bool).reshape(len(t), n), infeasible=status > 0,
    )  # fmt: skip
    params = scenario_params(sc) | {"plant": "flight", "rate_hz": record.rate_hz}
    return Result(sc.name, sc.text, team_arrays(sc, series), flight_summary(record, reference),
                  params)  # fmt: skip


# --- per-vehicle flights: one log per follower process, merged -----------------------
_SERIES = ("t", "dt", "compute", "x", "v", "u", "u_nominal", "delta_hat", "vhat", "modified",
           "status", "x_known", "state_age")  # fmt: skip


def save_follower_log(record: FlightRecord, follower: int, t0_wall_s: float, peers,
                      path: str | Path) -> None:  # fmt: skip
    """Follower process ``follower`` (0-based)'s flight, atomically as one .npz: its own
    rows of the per-tick log, and its events, outcome and peer-link statistics
    (``peers``: its :class:`~safehull.station.peers.PeerLink`, or None) as JSON."""
    i = follower
    log, n = record.log, record.n
    arrays = {
        "t": np.array(log.t, dtype=float),
        "dt": np.array(log.dt, dtype=float),
        "compute": np.array(log.compute, dtype=float),
    }
    for name in ("x", "v", "u", "u_nominal", "delta_hat", "vhat"):
        arrays[name] = _series(log, name, (n, 3))[:, i]
    # where it last heard each other follower: the team's record if a process dies
    arrays["x_known"] = _series(log, "x", (n, 3))
    arrays["state_age"] = _series(log, "state_age", (n,))[:, i]
    arrays["modified"] = np.array(log.modified, dtype=bool).reshape(len(log.t), n)[:, i]
    arrays["status"] = np.array(log.status, dtype=np.int64).reshape(len(log.t), n)[:, i]
    delays = np.array(peers.delays if peers is not None else [], dtype=float)
    meta = {
        "follower": i,
        "t0_wall_s": t0_wall_s,
        "abort_reason": record.abort_reason,
        "signal": record.signal,
        "lost": bool(record.lost[i]),
        "jumps": int(record.jumps[i]),
        "peers_lost": [j + 1 for j, lost in enumerate(record.lost) if lost and j != i],
        "peer_messages": int(delays.size),
        "peer_rejected": int(peers.rejected) if peers is not None else 0,
        "peer_dropped_by_faults": int(peers.out.dropped) if peers is not None else 0,
        "peer_delay_median_s": float(np.median(delays)) if delays.size else None,
        "peer_delay_p99_s": float(np.percentile(delays, 99)) if delays.size else None,
        "events": [list(e) for e in log.events],
        "round_trip_ns": [int(r) for r in log.round_trip],
        "setpoint_age_s": [float(a) for a in log.setpoint_age],
        "setpoints_stale": {str(k): int(v) for k, v in log.setpoints_stale.items()},
        "infeasibility": record.infeasibility,
    }
    from safehull.atomic import write_bytes_atomic

    buffer = io.BytesIO()
    np.savez(buffer, meta=np.array(json.dumps(meta)), **arrays)
    write_bytes_atomic(Path(path), buffer.getvalue())


def load_follower_log(path: str | Path) -> tuple[dict, dict]:
    with np.load(path, allow_pickle=False) as data:
        meta = json.loads(str(data["meta"]))
        return meta, {name: data[name] for name in _SERIES}


def merge_follower_logs(scenario, cfg, logs: dict, failures: dict | None = None):
    """One flight from the follower processes' logs, on a common time grid.

    Parameters
    ----------
    logs : {follower (0-based): (meta, arrays)} from :func:`load_follower_log`
    failures : {follower: reason} for processes that left no log

    Returns
    -------
    A :class:`FlightRecord` for :func:`flight_summary` and :func:`flight_result`. The
    grid is the mission's period from 0 to the last tick of any process (mission times
    agree: the processes share the start); positions, velocities and estimates are
    interpolated linearly, commands and statuses held from the follower's latest tick.
    A follower after its last tick is NOT_FLOWN at its last position; one whose process
    left no log, NOT_FLOWN throughout, at the positions the others last heard from it.
    """
    failures = dict(failures or {})
    n = scenario.n_followers
    period = 1.0 / cfg.rate_hz
    ends = [a["t"][-1] for _, a in logs.values() if len(a["t"])]
    grid = np.arange(0.0, (max(ends) if ends else -1.0) + 0.5 * period, period)
    merged = FlightLog()
    T = len(grid)
    x = np.full((T, n, 3), np.nan)
    series = {name: np.zeros((T, n, 3)) for name in ("v", "u", "u_nominal", "delta_hat", "vhat")}
    modified = np.zeros((T, n), dtype=bool)
    status = np.full((T, n), NOT_FLOWN, dtype=np.int64)
    t0 = min((m["t0_wall_s"] for m, _ in logs.values()), default=0.0)
    processes, aborts, signal_ = [], [], None
    lost, jumps = [True] * n, [0] * n  # a follower with no log is lost
    periods, events, unlisted = 0, [], 0
    for i in range(n):
        if i not in logs:
            failures.setdefault(i, "left no log")
            continue
        meta, a = logs[i]
        lost[i], jumps[i] = bool(meta["lost"]), int(meta["jumps"])
        shift = meta["t0_wall_s"] - t0
        for when, who, text in meta["events"]:
            merged.events.append((round(when + shift, 3), who if who is not None else i + 1, text))
        own = meta.get("infeasibility") or {}
        periods += own.get("infeasible_periods") or 0
        events += own.get("infeasible_events") or []
        unlisted += own.get("infeasible_events_unlisted") or 0
        if meta["abort_reason"]:
            aborts.append(f"follower {i + 1}: {meta['abort_reason']}")
        signal_ = signal_ if signal_ is not None else meta["signal"]
        merged.dt += a["dt"].tolist()
        merged.round_trip += meta["round_trip_ns"]
        merged.setpoint_age += meta.get("setpoint_age_s", [])
        for k, count in meta.get("setpoints_stale", {}).items():
            merged.setpoints_stale[int(k)] = count
        merged.state_age += a["state_age"].tolist()
        merged.compute += a["compute"].tolist()
        processes.append(
            {"follower": i + 1, "ticks": len(a["t"])}
            | {k: meta[k] for k in ("peer_messages", "peer_rejected", "peer_dropped_by_faults",
                                    "peer_delay_median_s", "peer_delay_p99_s", "peers_lost")}
            | {"compute_p99_s": float(np.percentile(a["compute"], 99)) if len(a["t"]) else None}
        )  # fmt: skip
        if not len(a["t"]):
            continue
        ti = a["t"]
        for k in range(3):
            x[:, i, k] = np.interp(grid, ti, a["x"][:, k])
            for name in ("v", "delta_hat", "vhat"):
                series[name][:, i, k] = np.interp(grid, ti, a[name][:, k])
        held = np.clip(np.searchsorted(ti, grid, side="right") - 1, 0, len(ti) - 1)
        for name in ("u", "u_nominal"):
            series[name][:, i] = a[name][held]
        modified[:, i] = a["modified"][held]
        status[:, i] = np.where(grid <= ti[-1] + period, a["status"][held], NOT_FLOWN)
    for i, reason in sorted(failures.items()):
        aborts.append(f"follower {i + 1}: process {reason}")
        for _meta, a in (logs[j] for j in sorted(logs)):
            if len(a["t"]) and np.isfinite(a["x_known"][:, i]).all():
                for k in range(3):
                    x[:, i, k] = np.interp(grid, a["t"], a["x_known"][:, i, k])
                break
    merged.events.sort(key=lambda e: e[0])
    events.sort(key=lambda e: (e["start_s"], e["follower"]))
    merged.t = grid.tolist()
    merged.x, merged.v = list(x), list(series["v"])
    merged.u, merged.u_nominal = list(series["u"]), list(series["u_nominal"])
    merged.delta_hat, merged.vhat = list(series["delta_hat"]), list(series["vhat"])
    merged.modified, merged.status = list(modified), list(status)
    delays = [p["peer_delay_p99_s"] for p in processes if p["peer_delay_p99_s"] is not None]
    return FlightRecord(
        scenario=scenario,
        rate_hz=float(cfg.rate_hz),
        log=merged,
        lost=lost,
        jumps=jumps,
        abort_reason="; ".join(aborts) or None,
        signal=signal_,
        infeasibility={
            "infeasible_periods": periods,
            "infeasible_events": events[:LISTED_EVENTS],
            "infeasible_events_unlisted": unlisted + max(0, len(events) - LISTED_EVENTS),
        },
        extra_metrics={
            "architecture": "per-vehicle",
            "peer_delay_p99_s": max(delays) if delays else None,
            "processes": processes,
        },
    )
