"""The record of a flight: its per-tick log, its metrics (named as a simulation's where
they mean the same), and the flight as a :class:`~safehull.results.Result`, so that
``safehull compare`` overlays a flight and a simulation."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..leaders import evaluate_leaders

#: The log's status of a follower whose vehicle is lost (its law's output is not sent).
NOT_FLOWN = -1


def nearest_margins(x: np.ndarray, metric: np.ndarray, safe_distance: float):
    """Each follower's ||Lambda^-1 x_ij|| - D_s to its nearest follower, and which (0-based),
    at every sample of positions x (T, N, 3); inf / -1 where alone or unknown."""
    n = x.shape[1]
    if n < 2 or len(x) == 0:
        return np.full(x.shape[:2], np.inf), np.full(x.shape[:2], -1, dtype=np.int64)
    diff = x[:, :, None, :] - x[:, None, :, :]
    dist = np.sqrt((diff**2 * metric).sum(-1))
    dist[:, np.arange(n), np.arange(n)] = np.inf
    dist = np.where(np.isfinite(dist), dist, np.inf)
    return dist.min(axis=2) - safe_distance, dist.argmin(axis=2).astype(np.int64)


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


def _series(log, name: str, shape: tuple) -> np.ndarray:
    values = getattr(log, name)
    return np.array(values, dtype=float).reshape((len(values), *shape))


def flight_summary(self, reference=None) -> dict:
    """A station's flight metrics (the names of a simulation's where they mean the same),
    with how far it went from ``reference`` (a simulated Result) if given."""
    sc = self.scenario
    n = self.n
    t = np.array(self.log.t, dtype=float)
    x = _series(self.log, "x", (n, 3))
    u = _series(self.log, "u", (n, 3))
    status = np.array(self.log.status, dtype=np.int64).reshape(len(t), n)
    flown = status != NOT_FLOWN
    margin, nearest = nearest_margins(x, sc.metric, float(sc.config.safety.safe_distance_m))
    out = {
        "scenario": sc.name,
        "status": "aborted" if self.abort_reason else "ok",
        "abort_reason": self.abort_reason,
        "signal": self.signal,
        "plant": "flight",
        "ticks": len(t),
        "rate_hz": self.cfg.rate_hz,
    }
    dts = np.array(self.log.dt) if self.log.dt else np.zeros(1)
    compute = np.array(self.log.compute) if self.log.compute else np.zeros(1)
    period = 1.0 / self.cfg.rate_hz
    out["tick_dt_median_s"] = float(np.median(dts))
    out["tick_dt_p99_s"] = float(np.percentile(dts, 99))
    out["tick_dt_max_s"] = float(dts.max())
    out["tick_jitter_p99_s"] = float(np.percentile(np.abs(dts - period), 99))
    out["deadline_misses"] = int((dts > 1.5 * period).sum())
    out["tick_compute_median_s"] = float(np.median(compute))
    out["tick_compute_p99_s"] = float(np.percentile(compute, 99))
    finite = np.isfinite(margin)
    if finite.any():
        s, i = np.unravel_index(np.argmin(np.where(finite, margin, np.inf)), margin.shape)
        out["min_safety_margin_m"] = float(margin[s, i])
        out["min_safety_margin_pair"] = sorted([int(i) + 1, int(nearest[s, i]) + 1])
        out["min_safety_margin_time_s"] = float(t[s])
    else:
        out["min_safety_margin_m"] = None
    out["collision_steps"] = int((np.where(finite, margin, np.inf) < 0).any(axis=1).sum())
    gravity = self.gravity if sc.config.safety.input_form == "acceleration" else 0.0
    excess = np.abs(u + gravity).max(axis=2) - sc.alpha[None, :]
    out["max_input_violation"] = float(max(0.0, np.where(flown, excess, -np.inf).max(initial=0.0)))
    out["qp_infeasible_steps"] = int((status > 0).sum())
    ticks = max(1, int(flown.sum()))
    modified = np.array(self.log.modified, dtype=bool).reshape(len(t), n)
    out["qp_modified_fraction"] = float((modified & flown).sum() / ticks)
    if len(t):
        p, _, _ = evaluate_leaders(sc.maneuver, t)
        x_d = np.einsum("nm,tmk->tnk", sc.graph.weights, p)
        error = np.linalg.norm(x - x_d, axis=-1)
        out["containment_error_final_max_m"] = float(error[-1][flown[-1]].max(initial=0.0))
    out["lost_followers"] = [i + 1 for i, tr in enumerate(self.tracks) if tr.lost]
    out["position_jumps_refused"] = int(sum(tr.jumps for tr in self.tracks))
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
    out["events"] = [list(e) for e in self.log.events]
    return out


def flight_result(self, reference=None):
    """The flight as a :class:`~safehull.results.Result` (result.h5 like a simulation's,
    so ``safehull compare`` overlays a flight and a simulation)."""
    from ..results import Result, scenario_params

    sc = self.scenario
    n = self.n
    t = np.array(self.log.t, dtype=float)
    x = _series(self.log, "x", (n, 3))
    p, q, _ = evaluate_leaders(sc.maneuver, t)
    margin, nearest = nearest_margins(x, sc.metric, float(sc.config.safety.safe_distance_m))
    status = np.array(self.log.status, dtype=np.int64).reshape(len(t), n)
    u = _series(self.log, "u", (n, 3))
    arrays = {
        "t": t,
        "x": x,
        "v": _series(self.log, "v", (n, 3)),
        "u": u,
        "u_nominal": _series(self.log, "u_nominal", (n, 3)),
        "a": u + self.gravity,
        "x_desired": np.einsum("nm,tmk->tnk", sc.graph.weights, p),
        "v_desired": np.einsum("nm,tmk->tnk", sc.graph.weights, q),
        "leader_p": p,
        "leader_q": q,
        "delta_hat": _series(self.log, "delta_hat", (n, 3)),
        "vhat_desired": _series(self.log, "vhat", (n, 3)),
        "pair_margin": margin,
        "nearest_follower": nearest + 1,
        "qp_modified": np.array(self.log.modified, dtype=bool).reshape(len(t), n),
        "qp_infeasible": status > 0,
    }
    params = scenario_params(sc) | {"plant": "flight", "rate_hz": self.cfg.rate_hz}
    return Result(sc.name, sc.text, arrays, flight_summary(self, reference), params)
