"""The figures of a sweep (``safehull sweep``): its rows as plain dicts, one per run."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def violation(row) -> bool | None:
    """A pair below D_s in the run (None when it did not run)."""
    if row.get("status") in ("invalid", "error") or row.get("min_safety_margin_m") is None:
        return None
    return bool(row["min_safety_margin_m"] < 0.0 or (row.get("collision_steps") or 0) > 0)


def sweep_figures(rows, varied, out: Path) -> None:
    """A sweep's two figures into ``out``: the distribution of the runs' smallest safety
    margin (``sweep_margin.png``) and the probability of a violation against each numeric
    varied key (``sweep_violation.png``, ten bins for a continuous draw)."""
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
    fig, axes = plt.subplots(1, max(1, len(varied)), figsize=(4 * max(1, len(varied)), 3.2),
                             layout="constrained", squeeze=False)  # fmt: skip
    for ax, key in zip(axes[0], varied or [None], strict=False):
        if key is None:
            break
        points: dict = {}
        for r in rows:
            hit = violation(r)
            value = r.get(f"set:{key}")
            if hit is None or not isinstance(value, int | float):
                continue
            points.setdefault(value, []).append(hit)
        if points:
            xs = np.array(sorted(points))
            if len(xs) > 12:  # a continuous draw: ten bins
                edges = np.linspace(xs.min(), xs.max(), 11)
                grouped = {}
                for value, hits in points.items():
                    k = min(int(np.searchsorted(edges, value, side="right")) - 1, 9)
                    grouped.setdefault(0.5 * (edges[k] + edges[k + 1]), []).extend(hits)
                points = grouped
                xs = np.array(sorted(points))
            ax.plot(xs, [np.mean(points[x]) for x in xs], "o-")
        ax.set_ylim(-0.05, 1.05)
        ax.set_xlabel(key)
        ax.set_ylabel("P(a pair below D_s)")
    fig.savefig(out / "sweep_violation.png", dpi=120)
    plt.close(fig)
