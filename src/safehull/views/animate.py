"""An animation of a run: ``safehull animate RUN --out flight.mp4|.gif --speed 4``.

Each frame draws the followers with their downwash ellipsoids (the safe set's boundary
||Lambda^-1 (x - x_i)|| = D_s / 2 around each: two followers' ellipsoids touch exactly when
their pair reaches D_s), their trails, their targets x_id, the leaders and their convex
hull, walls and obstacles, and the closest pair highlighted, in 3-D or in a chosen plane
(x-y, x-z). Frames are drawn one at a time and handed to the encoder at once, so memory
does not grow with the length of the run: mp4 through imageio-ffmpeg (the ``video``
extra; its wheel ships the encoder), else GIF through Pillow (which keeps its frames, at
half size, until the end).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from safehull.atomic import atomic_path
from safehull.results.result import Result
from safehull.views.scene import draw_barriers, hull_faces, hull_outline
from safehull.views.style import follower_colors

#: Seconds of flight shown in each follower's trail.
TRAIL_S = 3.0
#: Frame size in pixels (multiples of 16, as H.264 wants).
FRAME_PX = (960, 720)
#: In 3-D, downwash ellipsoids are drawn for up to this many followers (else markers).
MAX_ELLIPSOIDS_3D = 30


def frame_samples(t: np.ndarray, speed: float, fps: float) -> np.ndarray:
    """The sample shown in each frame: the flight at ``speed`` times real time, ``fps``
    frames a second (the nearest logged sample at or before each frame's time)."""
    if len(t) == 0:
        return np.zeros(0, dtype=int)
    times = np.arange(t[0], t[-1] + 1e-9, speed / fps)
    return np.clip(np.searchsorted(t, times + 1e-9, side="right") - 1, 0, len(t) - 1)


def auto_plane(result: Result) -> str:
    """ "3d" when the leaders' hull is a polytope (its points not coplanar) at some
    sample, else "xy" when they move in a horizontal plane (the paper's cases), "xz"
    when in a vertical one."""
    p = np.asarray(result["leader_p"], float)
    if p.shape[1] >= 4:
        for s in np.linspace(0, len(p) - 1, min(len(p), 50)).round().astype(int):
            centred = p[s] - p[s].mean(axis=0)
            sv = np.linalg.svd(centred, compute_uv=False)
            if sv[2] > 1e-6 * max(1.0, sv[0]):
                return "3d"
    spread = np.ptp(p.reshape(-1, 3), axis=0)
    return "xy" if spread[2] <= max(spread[0], spread[1]) else "xz"


def _closest_pair(margin_row, nearest_row) -> tuple[int, int] | None:
    finite = np.isfinite(margin_row) & (nearest_row > 0)
    if not finite.any():
        return None
    i = int(np.argmin(np.where(finite, margin_row, np.inf)))
    return i, int(nearest_row[i]) - 1


class _Scene:
    """The artists of one view, updated in place for each frame."""

    def __init__(self, result: Result, plane: str):
        from matplotlib.collections import EllipseCollection, LineCollection

        self.result = result
        self.plane = plane
        self.t = np.asarray(result["t"], float)
        self.x = np.asarray(result["x"], float)
        self.xd = np.asarray(result["x_desired"], float)
        self.p = np.asarray(result["leader_p"], float)
        self.margin = np.asarray(result["pair_margin"], float)
        self.nearest = np.asarray(result["nearest_follower"])
        n = self.x.shape[1]
        self.colors = follower_colors(n)
        params = result.params
        self.radius = 0.5 * float(params.get("safe_distance_m", 0.0))
        self.scale = float(params.get("downwash_scale", 1.0))
        dpi = 100
        self.fig = plt.figure(figsize=(FRAME_PX[0] / dpi, FRAME_PX[1] / dpi), dpi=dpi)
        lo = np.minimum(self.x.reshape(-1, 3).min(0), self.p.reshape(-1, 3).min(0))
        hi = np.maximum(self.x.reshape(-1, 3).max(0), self.p.reshape(-1, 3).max(0))
        pad = 0.06 * (hi - lo).max() + self.radius + 0.5
        lo, hi = lo - pad, hi + pad
        if plane == "3d":
            self.ax = self.fig.add_subplot(projection="3d")
            self.ax.set_xlim(lo[0], hi[0])
            self.ax.set_ylim(lo[1], hi[1])
            self.ax.set_zlim(lo[2], hi[2])
            span = hi - lo
            self.ax.set_box_aspect(np.maximum(span, span.max() / 3.0), zoom=1.25)
            self.fig.subplots_adjust(left=0.0, right=1.0, bottom=0.02, top=0.95)
            self.ax.set_zlabel("z (m)")
            from safehull.views.scene import draw_barriers_3d

            draw_barriers_3d(self.ax, params)
            self.dynamic = []
        else:
            self.axes = (0, 1) if plane == "xy" else (0, 2)
            a, b = self.axes
            self.ax = self.fig.add_subplot()
            # The whole flight in view at equal scales: the shorter range widened to the
            # frame's proportions (4:3), never a range cut.
            center, half = (lo + hi) / 2, (hi - lo) / 2
            ratio = FRAME_PX[0] / FRAME_PX[1]
            wide = max(half[a], half[b] * ratio)
            tall = max(half[b], half[a] / ratio)
            self.ax.set_xlim(center[a] - wide, center[a] + wide)
            self.ax.set_ylim(center[b] - tall, center[b] + tall)
            self.ax.set_aspect("equal", adjustable="box")
            draw_barriers(self.ax, params, plane)
            self.trails = LineCollection([], colors=self.colors, linewidths=0.8, alpha=0.6)
            self.ax.add_collection(self.trails)
            height = 2 * self.radius * (self.scale if plane == "xz" else 1.0)
            self.ellipses = EllipseCollection(
                np.full(n, 2 * self.radius), np.full(n, height), np.zeros(n), units="xy",
                offsets=self.x[0][:, [a, b]], offset_transform=self.ax.transData,
                facecolors="none", edgecolors=self.colors, linewidths=0.8,
            )  # fmt: skip
            self.ax.add_collection(self.ellipses)
            (self.hull,) = self.ax.plot([], [], color="0.3", lw=1.0)
            self.leaders = self.ax.scatter([], [], marker="^", color="0.2", s=30, zorder=4)
            self.targets = self.ax.scatter([], [], marker="x", color="tab:green", s=12,
                                           linewidths=0.8, zorder=3)  # fmt: skip
            self.followers = self.ax.scatter([], [], c=[], s=10, zorder=5)
            (self.pair,) = self.ax.plot([], [], color="tab:red", lw=2.0, zorder=6)
            self.label = self.ax.text(0.01, 0.99, "", transform=self.ax.transAxes, va="top",
                                      fontsize=9, family="monospace")  # fmt: skip
            self.ax.set_ylabel(f"{plane[1]} (m)")
            self.moving = [self.trails, self.ellipses, self.hull, self.leaders, self.targets,
                           self.followers, self.pair, self.label]  # fmt: skip
            for artist in self.moving:
                artist.set_animated(True)
            self.background = None
        self.ax.set_xlabel("x (m)")
        self.ax.grid(alpha=0.3)
        self.title = self.ax.set_title(result.scenario_name if plane != "3d" else "")

    def draw(self, s: int) -> np.ndarray:
        """Frame of sample s, as an (H, W, 3) uint8 image."""
        t = self.t
        first = int(np.searchsorted(t, t[s] - TRAIL_S))
        pair = _closest_pair(self.margin[s], self.nearest[s])
        closest = (
            ""
            if pair is None
            else (f"; closest pair {pair[0] + 1}-{pair[1] + 1}: {self.margin[s, pair[0]]:+.2f} m")
        )
        label = f"{self.result.scenario_name}  t = {t[s]:6.2f} s{closest}"
        if self.plane == "3d":
            self._draw_3d(s, first, pair)
            self.title.set_text(label)
            self.fig.canvas.draw()
            return np.asarray(self.fig.canvas.buffer_rgba())[..., :3].copy()
        a, b = self.axes
        self.trails.set_segments(list(np.transpose(self.x[first : s + 1][:, :, [a, b]],
                                                   (1, 0, 2))))  # fmt: skip
        self.ellipses.set_offsets(self.x[s][:, [a, b]])
        ring = hull_outline(self.p[s][:, [a, b]])
        self.hull.set_data(ring[:, 0], ring[:, 1])
        self.leaders.set_offsets(self.p[s][:, [a, b]])
        self.targets.set_offsets(self.xd[s][:, [a, b]])
        self.followers.set_offsets(self.x[s][:, [a, b]])
        self.followers.set_color(self.colors)
        if pair is None:
            self.pair.set_data([], [])
        else:
            ends = self.x[s][list(pair)]
            self.pair.set_data(ends[:, a], ends[:, b])
        self.label.set_text(label)
        # Blitting: the axes, grid, walls and obstacles are drawn once; each frame draws
        # only the moving artists over a copy of that background.
        canvas = self.fig.canvas
        if self.background is None:
            canvas.draw()
            self.background = canvas.copy_from_bbox(self.fig.bbox)
        canvas.restore_region(self.background)
        for artist in self.moving:
            self.ax.draw_artist(artist)
        return np.asarray(canvas.buffer_rgba())[..., :3].copy()

    def _draw_3d(self, s: int, first: int, pair) -> None:
        from mpl_toolkits.mplot3d.art3d import Poly3DCollection

        for artist in self.dynamic:
            artist.remove()
        ax, x, n = self.ax, self.x[s], self.x.shape[1]
        out = []
        for i in range(n):
            trail = self.x[first : s + 1, i]
            out += ax.plot(trail[:, 0], trail[:, 1], trail[:, 2], color=self.colors[i],
                           lw=0.7, alpha=0.6)  # fmt: skip
        faces = hull_faces(self.p[s])
        if len(faces[0]) >= 3:
            out.append(
                ax.add_collection3d(
                    Poly3DCollection(
                        faces, facecolor="0.6", edgecolor="0.3", alpha=0.12, linewidths=0.5
                    )
                )
            )
        out.append(ax.scatter(*self.p[s].T, marker="^", color="0.2", s=30, depthshade=False))
        out.append(ax.scatter(*self.xd[s].T, marker="x", color="tab:green", s=10,
                              depthshade=False))  # fmt: skip
        if n <= MAX_ELLIPSOIDS_3D and self.radius > 0:
            u, v = np.linspace(0, 2 * np.pi, 13), np.linspace(0, np.pi, 7)
            ex = self.radius * np.outer(np.cos(u), np.sin(v))
            ey = self.radius * np.outer(np.sin(u), np.sin(v))
            ez = self.radius * self.scale * np.outer(np.ones_like(u), np.cos(v))
            for i in range(n):
                out.append(
                    ax.plot_wireframe(
                        x[i, 0] + ex,
                        x[i, 1] + ey,
                        x[i, 2] + ez,
                        color=self.colors[i],
                        lw=0.3,
                        alpha=0.5,
                    )
                )
        out.append(ax.scatter(*x.T, c=self.colors, s=10, depthshade=False))
        if pair is not None:
            ends = x[list(pair)]
            out += ax.plot(ends[:, 0], ends[:, 1], ends[:, 2], color="tab:red", lw=2.0)
        self.dynamic = out


def animate(
    result: Result,
    out: str | Path,
    speed: float = 4.0,
    fps: float = 20.0,
    plane: str = "auto",
    progress: Callable[[float], None] | None = None,
) -> tuple[Path, int]:
    """Write the animation of ``result`` to ``out`` (.mp4 or .gif), atomically.

    Parameters
    ----------
    speed : flight seconds per video second
    fps : frames per video second
    plane : "3d", "xy", "xz", or "auto" (:func:`auto_plane`)
    progress : called with the fraction of frames written

    Returns
    -------
    (path written, frames). An .mp4 asked for without imageio-ffmpeg is written as .gif
    beside it (the returned path says which).
    """
    if plane == "auto":
        plane = auto_plane(result)
    if plane not in ("3d", "xy", "xz"):
        raise ValueError(f"plane must be auto, 3d, xy or xz, not {plane!r}")
    if not (speed > 0 and fps > 0):
        raise ValueError("speed and fps must be > 0")
    out = Path(out)
    if out.suffix.lower() not in (".mp4", ".gif"):
        raise ValueError(f"{out}: the animation is written as .mp4 or .gif")
    if out.suffix.lower() == ".mp4" and not _have_ffmpeg():
        out = out.with_suffix(".gif")
    samples = frame_samples(np.asarray(result["t"], float), speed, fps)
    scene = _Scene(result, plane)
    try:
        with atomic_path(out) as tmp:
            writer = _writer(tmp, out.suffix.lower(), fps)
            try:
                for k, s in enumerate(samples):
                    writer.append(scene.draw(int(s)))
                    if progress is not None:
                        progress((k + 1) / len(samples))
            finally:
                writer.close()
    finally:
        plt.close(scene.fig)
    return out, len(samples)


def _have_ffmpeg() -> bool:
    try:
        import imageio_ffmpeg

        imageio_ffmpeg.get_ffmpeg_exe()
        return True
    except (ImportError, RuntimeError, OSError):
        return False


class _Mp4Writer:
    def __init__(self, path: Path, fps: float):
        import imageio_ffmpeg

        self.gen = imageio_ffmpeg.write_frames(
            str(path), FRAME_PX, fps=fps, codec="libx264", pix_fmt_out="yuv420p", quality=7,
            macro_block_size=16, output_params=["-f", "mp4"],
        )  # fmt: skip
        self.gen.send(None)

    def append(self, image: np.ndarray) -> None:
        self.gen.send(np.ascontiguousarray(image))

    def close(self) -> None:
        self.gen.close()


class _GifWriter:
    """The GIF fallback: Pillow writes a GIF from all its frames at the end, so each is
    kept, halved and quantized (0.17 MB a frame): the mp4 path streams, this one does not."""

    def __init__(self, path: Path, fps: float):
        self.path, self.duration, self.frames = path, int(round(1000 / fps)), []

    def append(self, image: np.ndarray) -> None:
        from PIL import Image

        half = Image.fromarray(image).resize((FRAME_PX[0] // 2, FRAME_PX[1] // 2))
        self.frames.append(half.quantize(colors=128))

    def close(self) -> None:
        if self.frames:
            self.frames[0].save(
                self.path,
                format="GIF",
                save_all=True,
                append_images=self.frames[1:],
                duration=self.duration,
                loop=0,
            )


def _writer(path: Path, suffix: str, fps: float):
    return _Mp4Writer(path, fps) if suffix == ".mp4" else _GifWriter(path, fps)
