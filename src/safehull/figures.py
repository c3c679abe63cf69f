"""The paper's figures from a :class:`~safehull.results.Result` (PNG and PDF).

- ``trajectories``: x-y paths with formation snapshots (Fig. 2)
- ``safety_margin``: ||Lambda^-1 x_ij|| per pair against D_s (Fig. 4)
- ``tracking_error``: x_i - x_id per follower and axis (Figs. 5, 6)
- ``control_input``: commanded acceleration against the bound alpha (Fig. 7)

:func:`save_comparison` overlays two runs (Case 1 against Case 2).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .control.ecbf import downwash_metric, ellipsoidal_distances  # noqa: E402
from .results import Result, atomic_path  # noqa: E402

FORMATS = ("png", "pdf")
FOLLOWER_COLORS = (
    "tab:blue",
    "tab:orange",
    "tab:green",
    "tab:red",
    "tab:purple",
    "tab:brown",
    "tab:pink",
    "tab:olive",
    "tab:cyan",
)


def _plain(text: str) -> str:
    """Text shown as written: a '$' in a scenario name must not start mathtext."""
    return str(text).replace("$", r"\$")


def _color(i: int) -> str:
    return FOLLOWER_COLORS[i % len(FOLLOWER_COLORS)]


def _save(fig, directory: Path, stem: str) -> list[Path]:
    paths = []
    for fmt in FORMATS:
        target = directory / f"{stem}.{fmt}"
        with atomic_path(target) as tmp:
            fig.savefig(tmp, format=fmt, dpi=130, bbox_inches="tight")
        paths.append(target)
    plt.close(fig)
    return paths


def _input_series(result: Result) -> tuple[np.ndarray, str]:
    if result.params.get("input_form", "acceleration") == "literal":
        return result["u"], "u_i"
    return result["a"], "a_i = u_i + g"


def _snapshot_indices(t: np.ndarray, count: int = 7) -> np.ndarray:
    return np.unique(np.searchsorted(t, np.linspace(t[0], t[-1], count)).clip(0, len(t) - 1))


def draw_barriers(ax, params: dict) -> None:
    """Walls (segments as thick lines, half-spaces as lines where they cut the x-y plane)
    and obstacles (circles: cylinders, spheres at their largest) in an x-y plot."""
    from matplotlib.patches import Circle

    for k, wall in enumerate(params.get("walls", [])):
        label = "walls" if k == 0 else None
        if "start" in wall:
            xs, ys = zip(wall["start"], wall["end"], strict=True)
            width = max(2.0, 72.0 * wall.get("thickness_m", 0.0) / 2.0)
            ax.plot(xs, ys, color="0.15", lw=width, solid_capstyle="round", label=label)
        else:
            n, c = np.asarray(wall["normal"], float), float(wall["offset_m"])
            if abs(n[0]) + abs(n[1]) > 1e-9:  # n . x = c in the plane z = 0 of the plot
                point = n[:2] * c / (n[:2] @ n[:2])
                ax.axline(point, point + np.array([-n[1], n[0]]), color="0.15", lw=2.0,
                          label=label)  # fmt: skip
    for k, obstacle in enumerate(params.get("obstacles", [])):
        circle = Circle(obstacle["center"][:2], obstacle["radius_m"], color="0.35", alpha=0.6,
                        label="obstacles" if k == 0 else None)  # fmt: skip
        ax.add_patch(circle)


def plot_trajectories(result: Result, ax=None, label_suffix: str = "", style: str = "-"):
    """Fig. 2: x-y trajectories of followers and leaders with formation snapshots, walls
    and obstacles."""
    t, x, p = result["t"], result["x"], result["leader_p"]
    own = ax is None
    if own:
        fig, ax = plt.subplots(figsize=(7, 7))
        draw_barriers(ax, result.params)
    for j in range(p.shape[1]):
        ax.plot(
            p[:, j, 0],
            p[:, j, 1],
            color="0.6",
            lw=0.8,
            ls=":",
            label="leaders" if j == 0 and not label_suffix else None,
        )
    for i in range(x.shape[1]):
        ax.plot(
            x[:, i, 0],
            x[:, i, 1],
            color=_color(i),
            lw=1.2,
            ls=style,
            label=f"follower {i + 1}{label_suffix}",
        )
    if own:
        for s in _snapshot_indices(t):
            hull = np.vstack([p[s, :, :2], p[s, :1, :2]])
            ax.plot(hull[:, 0], hull[:, 1], color="0.3", lw=0.8)
            ax.scatter(p[s, :, 0], p[s, :, 1], marker="^", color="0.3", s=18, zorder=3)
            ax.scatter(
                x[s, :, 0], x[s, :, 1], c=[_color(i) for i in range(x.shape[1])], s=14, zorder=4
            )
            ax.annotate(
                f"{t[s]:.0f} s",
                p[s, 0, :2],
                fontsize=7,
                color="0.3",
                xytext=(4, 2),
                textcoords="offset points",
            )
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title(f"{_plain(result.scenario_name)}: trajectories in the x-y plane")
        ax.set_aspect("equal", adjustable="datalim")
        ax.legend(fontsize=8, loc="best")
        ax.grid(alpha=0.3)
        return fig
    return None


def pair_distances(result: Result) -> tuple[np.ndarray, np.ndarray]:
    """||Lambda^-1 x_ij|| of every follower pair from the logged positions, (T, P), and the
    pairs (P, 2), 1-based."""
    x = np.ascontiguousarray(result["x"], dtype=float)
    n = x.shape[1]
    i, j = np.triu_indices(n, k=1)
    out = np.zeros((x.shape[0], len(i)))
    metric = downwash_metric(float(result.params.get("downwash_scale", 1.0)))
    ellipsoidal_distances(x, i.astype(np.int64), j.astype(np.int64), metric, out)
    return out, np.stack([i + 1, j + 1], axis=1)


def plot_safety_margin(result: Result, ax=None, label_suffix: str = "", style: str = "-"):
    """Fig. 4: ||Lambda^-1 x_ij|| for every follower pair against D_s."""
    t = result["t"]
    distances, pairs = pair_distances(result)
    safe = result.params.get("safe_distance_m", 0.0)
    own = ax is None
    if own:
        fig, ax = plt.subplots(figsize=(8, 4))
    for col, (i, j) in enumerate(pairs):
        ax.plot(t, distances[:, col], lw=1.0, ls=style, label=f"pair {i}-{j}{label_suffix}")
    if own:
        ax.axhline(safe, color="k", lw=1.2, ls="--", label=f"D_s = {safe:g} m")
        ax.set_xlabel("t (s)")
        ax.set_ylabel("||Λ⁻¹ (x_i − x_j)|| (m)")
        ax.set_title(f"{_plain(result.scenario_name)}: inter-agent distance (ellipsoidal)")
        ax.legend(fontsize=8, ncol=2)
        ax.grid(alpha=0.3)
        return fig
    return None


def _per_follower_axes(t, series, unit, title):
    """One subplot per follower with its x, y, z components of ``series`` (T, N, 3)."""
    n = series.shape[1]
    fig, axes = plt.subplots(n, 1, figsize=(8, 2.2 * n), sharex=True, squeeze=False)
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


def plot_tracking_error(result: Result):
    """Figs. 5-6: containment tracking error x_i - x_id per follower and axis."""
    fig, _ = _per_follower_axes(
        result["t"],
        result["x"] - result["x_desired"],
        "m",
        f"{_plain(result.scenario_name)}: tracking error x_i − x_id",
    )
    return fig


def plot_control_input(result: Result):
    """Fig. 7: commanded input per follower against the bound ±alpha."""
    series, name = _input_series(result)
    alpha = np.asarray(result.params.get("alpha", [np.nan] * series.shape[1]))
    fig, axes = _per_follower_axes(
        result["t"], series, "m/s²", f"{_plain(result.scenario_name)}: commanded {name} against ±α"
    )
    for i, ax in enumerate(axes):
        ax.axhline(alpha[i], color="k", ls="--", lw=1.0)
        ax.axhline(-alpha[i], color="k", ls="--", lw=1.0)
        limit = 1.6 * alpha[i] if np.isfinite(alpha[i]) else None
        if limit is not None and np.abs(series[:, i]).max() > limit:
            ax.set_ylim(-limit, limit)
            ax.text(0.01, 0.9, "clipped view", transform=ax.transAxes, fontsize=7)
    return fig


def save_figures(result: Result, directory: str | Path) -> list[Path]:
    """Write the four figures of a run as PNG and PDF into ``directory``."""
    directory = Path(directory)
    paths = []
    paths += _save(plot_trajectories(result), directory, "trajectories")
    paths += _save(plot_safety_margin(result), directory, "safety_margin")
    paths += _save(plot_tracking_error(result), directory, "tracking_error")
    paths += _save(plot_control_input(result), directory, "control_input")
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
    return _save(fig, directory, stem)


def save_comparison(
    a: Result, b: Result, directory: str | Path, labels: tuple[str, str] | None = None
) -> list[Path]:
    """Overlay two runs (e.g. nominal against ECBF-QP) and write ``compare_*`` figures."""
    directory = Path(directory)
    la, lb = (_plain(x) for x in (labels or (a.scenario_name, b.scenario_name)))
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
    paths += _save(fig, directory, "compare_trajectories")
    return paths
