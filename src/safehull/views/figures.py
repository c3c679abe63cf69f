"""The paper's figures from a :class:`~safehull.results.result.Result` (PNG and PDF), for any team.

- ``trajectories``: x-y paths with the leaders' hull at snapshot times (Fig. 2)
- ``trajectories_views``: x-y, x-z and a 3-D view with the hull, walls and obstacles
- ``safety_margin``: ||Lambda^-1 x_ij|| against D_s (Fig. 4): every pair for small teams;
  past PAIR_CURVES_FOLLOWERS followers the closest pair over time, quantile bands of each
  follower's nearest margin, and the closest pairs labelled
- ``tracking_error``: x_i - x_id (Figs. 5, 6): a panel per follower for small teams, else
  ||x_i - x_id|| as the worst follower and quantile bands
- ``control_input``: the commanded acceleration against alpha (Fig. 7), the same way

Followers take the paper's colour cycle up to LEGEND_FOLLOWERS, beyond that a perceptual
colormap by follower number with a colourbar. The hull is the leaders' convex hull
(:func:`hull_outline`; a segment or a point when degenerate). The three paper cases keep
the paper's look. :func:`save_comparison` overlays two runs (Case 1 against Case 2).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402

from safehull.metrics.margins import closest_pairs, pair_distances
from safehull.results.result import Result
from safehull.views.scene import draw_barriers, draw_barriers_3d, hull_faces, hull_outline
from safehull.views.style import (
    LEGEND_FOLLOWERS,
    MAX_HEIGHT_IN,
    PAIR_CURVES_FOLLOWERS,
    PANEL_FOLLOWERS,
    add_colorbar,
    follower_colors,
    plain_text,
    save_figure,
)


def _input_series(result: Result) -> tuple[np.ndarray, str]:
    if result.params.get("input_form", "acceleration") == "literal":
        return result["u"], "u_i"
    return result["a"], "a_i = u_i + g"


def _snapshot_indices(t: np.ndarray, count: int = 7) -> np.ndarray:
    return np.unique(np.searchsorted(t, np.linspace(t[0], t[-1], count)).clip(0, len(t) - 1))


# --- Geometry of the hull. -----------------------------------------------------------------


# --- Walls and obstacles. ------------------------------------------------------------------


# --- Trajectories. -------------------------------------------------------------------------


def _paths(ax, x: np.ndarray, axes: tuple[int, int], colors, style: str, label_suffix: str):
    n = x.shape[1]
    if n <= LEGEND_FOLLOWERS:
        for i in range(n):
            ax.plot(x[:, i, axes[0]], x[:, i, axes[1]], color=colors[i], lw=1.2, ls=style,
                    label=f"follower {i + 1}{label_suffix}")  # fmt: skip
    else:
        segments = np.transpose(x[:, :, list(axes)], (1, 0, 2))
        ax.add_collection(LineCollection(segments, colors=colors, linewidths=0.6,
                                         linestyles=style))  # fmt: skip
        ax.autoscale_view()


def _snapshots(ax, t, x, p, axes, colors, label: bool = True) -> None:
    """The leaders' hull and the team at snapshot times; each time labelled once, and a
    label skipped where it would overlap an earlier one (3 % of the view's span)."""
    span = np.ptp(np.concatenate([x[..., list(axes)].reshape(-1, 2),
                                  p[..., list(axes)].reshape(-1, 2)]), axis=0)  # fmt: skip
    span = np.where(span > 0, span, 1.0)
    placed: list[np.ndarray] = []
    size = 14 if x.shape[1] <= LEGEND_FOLLOWERS else 4
    for s in _snapshot_indices(t):
        ring = hull_outline(p[s][:, list(axes)])
        ax.plot(ring[:, 0], ring[:, 1], color="0.3", lw=0.8)
        ax.scatter(p[s, :, axes[0]], p[s, :, axes[1]], marker="^", color="0.3", s=18, zorder=3)
        ax.scatter(x[s, :, axes[0]], x[s, :, axes[1]], c=colors, s=size, zorder=4)
        if not label:
            continue
        anchor = ring[int(np.argmax(ring[:, 1]))]  # the hull's top vertex
        if any(np.all(np.abs(anchor - q) < 0.03 * span * np.array([4, 1])) for q in placed):
            continue
        placed.append(anchor)
        ax.annotate(f"{t[s]:.0f} s", anchor, fontsize=7, color="0.3", xytext=(2, 3),
                    textcoords="offset points")  # fmt: skip


def plot_trajectories(result: Result, ax=None, label_suffix: str = "", style: str = "-"):
    """Fig. 2: x-y trajectories of followers and leaders with the leaders' hull and the
    team at snapshot times, walls and obstacles."""
    t, x, p = result["t"], np.asarray(result["x"]), np.asarray(result["leader_p"])
    n = x.shape[1]
    colors = follower_colors(n)
    own = ax is None
    if own:
        fig, ax = plt.subplots(figsize=(7, 7))
        draw_barriers(ax, result.params)
    for j in range(p.shape[1]):
        ax.plot(p[:, j, 0], p[:, j, 1], color="0.6", lw=0.8, ls=":",
                label="leaders" if j == 0 and not label_suffix else None)  # fmt: skip
    _paths(ax, x, (0, 1), colors, style, label_suffix)
    if own:
        _snapshots(ax, t, x, p, (0, 1), colors)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title(f"{plain_text(result.scenario_name)}: trajectories in the x-y plane")
        ax.set_aspect("equal", adjustable="datalim")
        ax.legend(fontsize=8, loc="best")
        if n > LEGEND_FOLLOWERS:
            add_colorbar(fig, ax, n)
        ax.grid(alpha=0.3)
        return fig
    return None


def plot_views(result: Result):
    """The flight in x-y, x-z and 3-D: paths, the leaders' hull at snapshot times, walls
    and obstacles."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    t, x, p = result["t"], np.asarray(result["x"]), np.asarray(result["leader_p"])
    n = x.shape[1]
    colors = follower_colors(n)
    fig = plt.figure(figsize=(15, 5.2))
    for k, (plane, axes) in enumerate((("xy", (0, 1)), ("xz", (0, 2)))):
        ax = fig.add_subplot(1, 3, k + 1)
        _paths(ax, x, axes, colors, "-", "")
        _snapshots(ax, t, x, p, axes, colors, label=k == 0)
        draw_barriers(ax, result.params, plane)
        ax.set_xlabel("x (m)")
        ax.set_ylabel(f"{plane[1]} (m)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
        ax.set_title(f"{plane[0]}-{plane[1]}")
        if k == 0 and n <= LEGEND_FOLLOWERS:
            ax.legend(fontsize=7, loc="best")
    ax = fig.add_subplot(1, 3, 3, projection="3d")
    for i in range(n):
        ax.plot(x[:, i, 0], x[:, i, 1], x[:, i, 2], color=colors[i],
                lw=1.0 if n <= LEGEND_FOLLOWERS else 0.4)  # fmt: skip
    for s in _snapshot_indices(t, 3):
        faces = hull_faces(p[s])
        if len(faces[0]) >= 3:
            ax.add_collection3d(Poly3DCollection(faces, facecolor="0.6", edgecolor="0.3",
                                                 alpha=0.12, linewidths=0.5))  # fmt: skip
        else:
            ax.plot(*faces[0].T, color="0.3", lw=0.8)
        ax.scatter(*x[s].T, c=colors, s=8 if n <= LEGEND_FOLLOWERS else 2, depthshade=False)
    lo = np.minimum(x.reshape(-1, 3).min(axis=0), p.reshape(-1, 3).min(axis=0))
    hi = np.maximum(x.reshape(-1, 3).max(axis=0), p.reshape(-1, 3).max(axis=0))
    flat = hi - lo < 1e-6  # a planar team: an axis of zero extent (a singular projection)
    lo, hi = np.where(flat, lo - 0.5, lo), np.where(flat, hi + 0.5, hi)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    from matplotlib.ticker import MaxNLocator

    # A flat team keeps a readable height: no axis below a third of the longest.
    ax.set_box_aspect(np.maximum(hi - lo, float(np.max(hi - lo)) / 3.0 + 1e-9))
    ax.zaxis.set_major_locator(MaxNLocator(4))
    draw_barriers_3d(ax, result.params)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title("3-D")
    if n > LEGEND_FOLLOWERS:
        add_colorbar(fig, fig.axes, n)
    fig.suptitle(f"{plain_text(result.scenario_name)}: the flight, the leaders' hull at "
                 f"{', '.join(f'{t[s]:.0f}' for s in _snapshot_indices(t))} s")  # fmt: skip
    return fig


# --- Safety margin. ------------------------------------------------------------------------


def plot_safety_margin(result: Result, ax=None, label_suffix: str = "", style: str = "-"):
    """Fig. 4: ||Lambda^-1 x_ij|| against D_s; every pair for up to PAIR_CURVES_FOLLOWERS
    followers, else the closest pair over time with quantile bands of the followers'
    nearest-follower distance and the closest pairs labelled."""
    t = np.asarray(result["t"])
    safe = result.params.get("safe_distance_m", 0.0)
    n = int(result.params.get("n_followers", np.asarray(result["pair_margin"]).shape[1]))
    own = ax is None
    if own:
        fig, ax = plt.subplots(figsize=(8, 4))
    if n <= PAIR_CURVES_FOLLOWERS:
        distances, pairs = pair_distances(result)
        for col, (i, j) in enumerate(pairs):
            ax.plot(t, distances[:, col], lw=1.0, ls=style, label=f"pair {i}-{j}{label_suffix}")
    else:
        nearest = np.asarray(result["pair_margin"], float) + safe  # (T, N), inf: none
        with np.errstate(invalid="ignore"):
            shown = np.where(np.isfinite(nearest), nearest, np.nan)
            bands = np.nanpercentile(shown, [5, 50, 95], axis=1) if np.isfinite(shown).any() \
                else np.full((3, len(t)), np.nan)  # fmt: skip
        ax.fill_between(t, bands[0], bands[2], color="tab:blue", alpha=0.2,
                        label=f"5-95 % of followers' nearest{label_suffix}")  # fmt: skip
        ax.plot(t, bands[1], color="tab:blue", lw=0.8, ls=style, label=f"median{label_suffix}")
        ax.plot(
            t,
            np.nanmin(shown, axis=1, initial=np.inf, where=np.isfinite(shown)),
            color="tab:red",
            lw=1.2,
            ls=style,
            label=f"closest pair{label_suffix}",
        )
        for rank, (i, j, m, when) in enumerate(closest_pairs(result)):
            ax.annotate(f"{i}-{j}", (when, m + safe), fontsize=7, color="tab:red",
                        xytext=(3 + 22 * rank, -11), textcoords="offset points")  # fmt: skip
    if own:
        ax.axhline(safe, color="k", lw=1.2, ls="--", label=f"D_s = {safe:g} m")
        ax.set_xlabel("t (s)")
        ax.set_ylabel("||Λ⁻¹ (x_i − x_j)|| (m)")
        ax.set_title(f"{plain_text(result.scenario_name)}: inter-agent distance (ellipsoidal)")
        ax.legend(fontsize=8, ncol=2)
        ax.grid(alpha=0.3)
        return fig
    return None


# --- Per-follower series. ------------------------------------------------------------------


def _per_follower_axes(t, series, unit, title):
    """One subplot per follower with its x, y, z components of ``series`` (T, N, 3)."""
    n = series.shape[1]
    height = min(2.2, MAX_HEIGHT_IN / n)
    fig, axes = plt.subplots(n, 1, figsize=(8, height * n), sharex=True, squeeze=False)
    for i in range(n):
        ax = axes[i, 0]
        for k, name in enumerate("xyz"):
            ax.plot(t, series[:, i, k], lw=0.9, label=name)
        ax.set_ylabel(f"follower {i + 1} ({unit})")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=3, loc="upper right")
    axes[-1, 0].set_xlabel("t (s)")
    axes[0, 0].set_title(title)
    return fig, axes[:, 0]


def _team_bands(t, values, unit, title, reference=None):
    """A large team's (T, N) values: the worst follower, the 95 % and 50 % quantiles."""
    fig, ax = plt.subplots(figsize=(8, 4))
    worst = int(np.nanargmax(np.nanmax(values, axis=0)))
    q = np.nanpercentile(values, [50, 95], axis=1)
    ax.fill_between(t, 0, q[1], color="tab:blue", alpha=0.2, label="95 % of followers below")
    ax.plot(t, q[0], color="tab:blue", lw=0.9, label="median")
    ax.plot(t, np.nanmax(values, axis=1), color="tab:red", lw=1.0, label="largest")
    ax.plot(t, values[:, worst], color="k", lw=0.7, ls=":", label=f"follower {worst + 1}")
    if reference is not None:
        ax.axhline(reference[0], color="k", ls="--", lw=1.0, label=reference[1])
    ax.set_xlabel("t (s)")
    ax.set_ylabel(unit)
    ax.set_title(title)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return fig, ax


def plot_tracking_error(result: Result):
    """Figs. 5-6: containment tracking error x_i - x_id per follower and axis (a large
    team: ||x_i - x_id|| over the team)."""
    error = np.asarray(result["x"]) - np.asarray(result["x_desired"])
    title = f"{plain_text(result.scenario_name)}: tracking error x_i − x_id"
    if error.shape[1] > PANEL_FOLLOWERS:
        fig, _ = _team_bands(result["t"], np.linalg.norm(error, axis=-1), "||x_i − x_id|| (m)",
                             title)  # fmt: skip
        return fig
    fig, _ = _per_follower_axes(result["t"], error, "m", title)
    return fig


def plot_control_input(result: Result):
    """Fig. 7: commanded input per follower against the bound ±alpha (a large team: the
    largest component ||a_i||_inf over the team against max alpha)."""
    series, name = _input_series(result)
    series = np.asarray(series)
    alpha = np.asarray(result.params.get("alpha", [np.nan] * series.shape[1]))
    title = f"{plain_text(result.scenario_name)}: commanded {name} against ±α"
    if series.shape[1] > PANEL_FOLLOWERS:
        top = float(np.max(alpha))
        fig, ax = _team_bands(result["t"], np.abs(series).max(axis=-1), "||·||∞ (m/s²)", title,
                              reference=(top, f"α = {top:g} m/s²"))  # fmt: skip
        if np.isfinite(top) and np.abs(series).max() > 1.6 * top:
            ax.set_ylim(0, 1.6 * top)
        return fig
    fig, axes = _per_follower_axes(result["t"], series, "m/s²", title)
    for i, ax in enumerate(axes):
        ax.axhline(alpha[i], color="k", ls="--", lw=1.0)
        ax.axhline(-alpha[i], color="k", ls="--", lw=1.0)
        limit = 1.6 * alpha[i] if np.isfinite(alpha[i]) else None
        if limit is not None and np.abs(series[:, i]).max() > limit:
            ax.set_ylim(-limit, limit)
            ax.text(0.01, 0.9, "clipped view", transform=ax.transAxes, fontsize=7)
    return fig


def save_figures(result: Result, directory: str | Path) -> list[Path]:
    """Write the figures of a run as PNG and PDF into ``directory``."""
    directory = Path(directory)
    paths = []
    paths += save_figure(plot_trajectories(result), directory, "trajectories")
    paths += save_figure(plot_views(result), directory, "trajectories_views")
    paths += save_figure(plot_safety_margin(result), directory, "safety_margin")
    paths += save_figure(plot_tracking_error(result), directory, "tracking_error")
    paths += save_figure(plot_control_input(result), directory, "control_input")
    return paths


def _overlay(
    runs, series, ylabel, title, directory, stem, log=False, reference=None, ylim=None
) -> list[Path]:
    """One time-series figure with a curve per run (and an optional reference line)."""
    fig, ax = plt.subplots(figsize=(8, 4))
    for res, label, style in runs:
        (ax.semilogy if log else ax.plot)(res["t"], series(res), ls=style, lw=1.2, label=label)
    if reference is not None:
        ax.axhline(reference[0], color="k", ls=":", lw=1.2, label=reference[1])
    if ylim is not None and np.all(np.isfinite(ylim)):
        ax.set_ylim(*ylim)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both" if log else "major")
    return save_figure(fig, directory, stem)


def save_comparison(
    a: Result, b: Result, directory: str | Path, labels: tuple[str, str] | None = None
) -> list[Path]:
    """Overlay two runs (e.g. nominal against ECBF-QP) and write ``compare_*`` figures."""
    directory = Path(directory)
    la, lb = (plain_text(x) for x in (labels or (a.scenario_name, b.scenario_name)))
    paths = []

    runs = ((a, la, "--"), (b, lb, "-"))
    safe = b.params.get("safe_distance_m", 0.0)
    alpha = float(np.max(b.params.get("alpha", [np.nan])))
    paths += _overlay(
        runs,
        lambda r: r["pair_margin"].min(axis=1),
        "min ||Λ⁻¹ (x_i − x_j)|| − D_s (m)",
        "closest follower pair over time",
        directory,
        "compare_safety_margin",
        reference=(0.0, f"unsafe below (D_s = {safe:g} m)"),
    )
    paths += _overlay(
        runs,
        lambda r: np.maximum(np.linalg.norm(r["x"] - r["x_desired"], axis=-1).max(axis=1), 1e-6),
        "max_i ||x_i − x_id|| (m)",
        "containment error",
        directory,
        "compare_tracking_error",
        log=True,
    )
    paths += _overlay(
        runs,
        lambda r: np.abs(_input_series(r)[0]).max(axis=(1, 2)),
        "max_i ||a_i||∞ (m/s²)",
        "input against the bound (view clipped at 3α)",
        directory,
        "compare_control_input",
        reference=(alpha, f"α = {alpha:g} m/s²"),
        ylim=(0, 3 * alpha),
    )

    fig, ax = plt.subplots(figsize=(7, 7))
    plot_trajectories(a, ax=ax, label_suffix=f" ({la})", style="--")
    plot_trajectories(b, ax=ax, label_suffix=f" ({lb})", style="-")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    ax.set_title("x-y trajectories")
    paths += save_figure(fig, directory, "compare_trajectories")
    return paths
