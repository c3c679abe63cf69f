"""A run as an MCAP file for Foxglove (``safehull export RUN --mcap``): the channels of
:mod:`.foxglove_scene` sample by sample, the scenario and metrics attached, written
atomically. Message times are the run's times (s from 0, as nanoseconds)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from safehull._textio import strict_json
from safehull.atomic import atomic_path
from safehull.views.foxglove_scene import TeamChannels, TeamSample, time_ns

#: Default sample rate of an export, Hz: Foxglove's 3-D panel gains nothing above it, and a
#: 100 Hz paper case stays a few MB.
DEFAULT_RATE_HZ = 50.0


def sample_indices(t: np.ndarray, rate_hz: float | None) -> np.ndarray:
    """The samples kept at ``rate_hz`` (None: all): every k-th, and always the last."""
    count = len(t)
    if count == 0:
        return np.zeros(0, dtype=np.int64)
    if rate_hz is None or count < 2:
        return np.arange(count)
    step = float(np.median(np.diff(t)))
    stride = max(1, int(round(1.0 / (rate_hz * step)))) if step > 0 else 1
    kept = np.arange(0, count, stride)
    return kept if kept[-1] == count - 1 else np.append(kept, count - 1)


def padded_bounds(points, safe_distance: float, scale: float, extra: float = 0.5):
    """The region (lo, hi) of (K, 3) points (non-finite ones left out), padded by a
    follower's ellipsoid (D_s l) and ``extra`` m, down to the ground."""
    points = np.asarray(points, float).reshape(-1, 3)
    points = points[np.all(np.isfinite(points), axis=1)]
    if len(points) == 0:
        points = np.zeros((1, 3))
    pad = safe_distance * scale + extra
    lo, hi = points.min(axis=0) - pad, points.max(axis=0) + pad
    lo[2] = min(lo[2], 0.0)  # the ground is in view
    return lo, hi


def scene_bounds(result) -> tuple[np.ndarray, np.ndarray]:
    """The region a run covers (followers and leaders), padded by an ellipsoid and 0.5 m."""
    points = np.concatenate([np.asarray(result["x"], float).reshape(-1, 3),
                             np.asarray(result["leader_p"], float).reshape(-1, 3)])  # fmt: skip
    return padded_bounds(points, float(result.params.get("safe_distance_m", 0.0)),
                         float(result.params.get("downwash_scale", 1.0)))  # fmt: skip


def result_samples(result, rate_hz: float | None = DEFAULT_RATE_HZ) -> Iterator[TeamSample]:
    """The samples of a result as :class:`TeamSample` (at ``rate_hz``; None: every one)."""
    arrays = result.arrays
    t = np.asarray(result["t"], float)

    def get(name):
        return np.asarray(arrays[name]) if name in arrays else None

    x, p, att = get("x"), get("leader_p"), get("attitude")
    margin, nearest = get("pair_margin"), get("nearest_follower")
    wall, obstacle = get("wall_margin"), get("obstacle_margin")
    u, u_nominal = get("u"), get("u_nominal")
    modified, infeasible = get("qp_modified"), get("qp_infeasible")
    with np.errstate(invalid="ignore", over="ignore"):
        eso = (
            np.linalg.norm(get("delta") - get("delta_hat"), axis=-1)
            if "delta" in arrays and "delta_hat" in arrays
            else None
        )
        fto = (
            np.linalg.norm(get("v_desired") - get("vhat_desired"), axis=-1)
            if "v_desired" in arrays and "vhat_desired" in arrays
            else None
        )

    def at(a, k):
        return None if a is None else a[k]

    for k in sample_indices(t, rate_hz):
        yield TeamSample(
            t=float(t[k]),
            x=x[k],
            leader_p=p[k],
            attitude=at(att, k),
            pair_margin=at(margin, k),
            nearest_follower=at(nearest, k),
            wall_margin=at(wall, k),
            obstacle_margin=at(obstacle, k),
            u=at(u, k),
            u_nominal=at(u_nominal, k),
            modified=at(modified, k),
            infeasible=at(infeasible, k),
            eso_error=at(eso, k),
            fto_error=at(fto, k),
        )


def export_mcap(
    result, path: str | Path, rate_hz: float | None = DEFAULT_RATE_HZ, progress=None
) -> tuple[Path, int]:
    """Write ``result`` as an MCAP file at ``path`` (atomically); returns (path, samples).

    Channels and schemas: :data:`safehull.views.foxglove_scene.TOPICS`. The scenario's TOML
    and the metrics are attachments (``scenario.toml``, ``metrics.json``) and the header's
    facts MCAP metadata (``safehull``).

    Parameters
    ----------
    result : Result
    path : the .mcap file
    rate_hz : samples per second of run time kept (None: every logged sample)
    progress : callable(fraction), optional
    """
    import foxglove

    from safehull._version import __version__

    path = Path(path)
    t = np.asarray(result["t"], float)
    count = len(sample_indices(t, rate_hz))
    context = foxglove.Context()
    channels = TeamChannels(context, result.params, scene_bounds(result))
    with atomic_path(path) as tmp:
        writer = foxglove.open_mcap(tmp, allow_overwrite=True, context=context)
        try:
            start = time_ns(t[0]) if len(t) else 0
            channels.log_world(start)
            for done, sample in enumerate(result_samples(result, rate_hz)):
                channels.log_sample(time_ns(sample.t), sample)
                if progress is not None and done % 200 == 0:
                    progress(done / max(1, count))
            writer.write_metadata(
                "safehull",
                {
                    "scenario_name": result.scenario_name,
                    "safehull_version": __version__,
                    "status": str(result.metrics.get("status", "")),
                    "time": "message times are the run's times, s from 0",
                },
            )
            metrics = (strict_json(result.metrics, indent=2) + "\n").encode()
            writer.attach(
                log_time=start,
                create_time=start,
                name="scenario.toml",
                media_type="application/toml",
                data=result.scenario_text.encode(),
            )
            writer.attach(
                log_time=start,
                create_time=start,
                name="metrics.json",
                media_type="application/json",
                data=metrics,
            )
        finally:
            writer.close()
    return path, count
