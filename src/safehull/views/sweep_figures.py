"""The figures of a sweep (``safehull sweep``): its rows as plain dicts, one per run."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def violation(row) -> bool | None:
    """A pair below D_s in the run (None when it did not run)."""
    if row.get("status") in ("invalid", "error") or row.get("min_safety_margin_m") is None:
        return None
    return bool(row["min_safety_margin_m"] < 0.0 or (row.get("collision_steps") or 0) > 0)


def grouped_by_value(pairs, bins: int = 10) -> dict:
    """(value, y) pairs grouped by value: {value: [y, ...]}; more than 12 distinct values (a
    continuous draw) are put into ``bins`` equal bins, keyed by the bins' centres."""
    points: dict = {}
    for value, y in pairs:
        points.setdefault(value, []).append(y)
    xs = np.array(sorted(points))
    if len(xs) <= 12:
        return points
    edges = np.linspace(xs.min(), xs.max(), bins + 1)
    grouped: dict = {}
    for value, ys in points.items():
        k = min(int(np.searchsorted(edges, value, side="right")) - 1, bins - 1)
        grouped.setdefault(0.5 * (edges[k] + edges[k + 1]), []).extend(ys)
    return grouped


def _numeric(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and np.isfinite(value)


def sweep_figures(rows, varied, out: Path, metrics=()) -> None:
    """A sweep's figures into ``out``: the distribution of the runs' smallest safety margin
    (``sweep_margin.png``), the probability of a violation against each numeric varied key
    (``sweep_violation.png``, ten bins for a continuous draw) and, for ``metrics``, each
    metric's median and range against each varied key (``sweep_metrics.png``: what the
    varied keys change when no run loses its margin)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    margins = [r["min_safety_margin_m"] for r in rows
               if r.get("min_safety_margin_m") is not None]  # fmt: skip
    fig, ax = plt.subplots(figsize=(6, 3.5), layout="constrained")
    if margins:
        ax.hist(margins, bins=min(40, max(5, len(margins) // 5)), color="tab:blue")
    ax.axvline(0.0, color="tab:red", lw=1)
    ax.set_xlabel("smallest safety margin of the run (m)")
    ax.set_ylabel("runs")
    ax.set_title(f"{len(margins)} runs")
    fig.savefig(out / "sweep_margin.png", dpi=120)
    plt.close(fig)
    keys = list(varied) or [None]
    fig, axes = plt.subplots(1, len(keys), figsize=(4 * len(keys), 3.2), layout="constrained",
                             squeeze=False)  # fmt: skip
    for ax, key in zip(axes[0], keys, strict=True):
        if key is None:
            break
        pairs = [(r.get(f"set:{key}"), violation(r)) for r in rows]
        points = grouped_by_value([(v, h) for v, h in pairs if h is not None and _numeric(v)])
        if points:
            xs = sorted(points)
            ax.plot(xs, [np.mean(points[x]) for x in xs], "o-")
        ax.set_ylim(-0.05, 1.05)
        ax.set_xlabel(key)
        ax.set_ylabel("P(a pair below D_s)")
    fig.savefig(out / "sweep_violation.png", dpi=120)
    plt.close(fig)
    shown = [m for m in metrics if m != "status"][:6]
    if shown and varied:
        _metric_figure(plt, rows, list(varied), shown, out / "sweep_metrics.png")


def _metric_figure(plt, rows, varied, metrics, path: Path) -> None:
    fig, axes = plt.subplots(len(metrics), len(varied), squeeze=False, layout="constrained",
                             figsize=(4 * len(varied), 2.2 * len(metrics)))  # fmt: skip
    for i, metric in enumerate(metrics):
        for j, key in enumerate(varied):
            ax = axes[i][j]
            pairs = [(r.get(f"set:{key}"), r.get(metric)) for r in rows
                     if r.get("status") not in ("invalid", "error")]  # fmt: skip
            points = grouped_by_value([(v, y) for v, y in pairs if _numeric(v) and _numeric(y)])
            if points:
                xs = sorted(points)
                ax.plot(xs, [np.median(points[x]) for x in xs], "o-", color="tab:blue")
                ax.fill_between(
                    xs,
                    [np.min(points[x]) for x in xs],
                    [np.max(points[x]) for x in xs],
                    color="tab:blue",
                    alpha=0.2,
                )
            if i == len(metrics) - 1:
                ax.set_xlabel(key)
            if j == 0:
                ax.set_ylabel(metric, fontsize=8)
    fig.savefig(path, dpi=120)
    plt.close(fig)
