"""How a run is drawn, shared by the figures and the animation: the follower colours (the
paper's cycle, then a colormap with a colourbar), page size, file formats, saving."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display is needed or opened
import matplotlib.pyplot as plt  # noqa: E402

from safehull.atomic import atomic_path  # noqa: E402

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


#: Up to this many followers each has a colour of the cycle and a legend entry.
LEGEND_FOLLOWERS = len(FOLLOWER_COLORS)


#: Up to this many followers the margin figure draws every pair (15 curves).
PAIR_CURVES_FOLLOWERS = 6


#: Up to this many followers the tracking and input figures have a panel per follower.
PANEL_FOLLOWERS = 6


#: The colormap past LEGEND_FOLLOWERS (perceptually uniform).
COLORMAP = "viridis"


#: Tallest figure, inches (a page).
MAX_HEIGHT_IN = 10.0


def plain_text(text: str) -> str:
    """Text shown as written: a '$' in a scenario name must not start mathtext."""
    return str(text).replace("$", r"\$")


def follower_colors(n: int) -> list:
    """One colour per follower: the cycle for small teams, the colormap beyond."""
    if n <= LEGEND_FOLLOWERS:
        return [FOLLOWER_COLORS[i] for i in range(n)]
    cmap = plt.get_cmap(COLORMAP)
    return [cmap(i / max(1, n - 1)) for i in range(n)]


def add_colorbar(fig, ax, n: int) -> None:
    """A colourbar of follower numbers (1..N) for a team drawn with the colormap."""
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize

    mappable = ScalarMappable(Normalize(1, n), plt.get_cmap(COLORMAP))
    fig.colorbar(mappable, ax=ax, label="follower", fraction=0.046, pad=0.04)


def save_figure(fig, directory: Path, stem: str) -> list[Path]:
    paths = []
    for fmt in FORMATS:
        target = directory / f"{stem}.{fmt}"
        with atomic_path(target) as tmp:
            fig.savefig(tmp, format=fmt, dpi=130, bbox_inches="tight")
        paths.append(target)
    plt.close(fig)
    return paths
