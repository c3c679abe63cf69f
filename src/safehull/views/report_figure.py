"""The report's figure of one run (a Plotly figure dict): the 3-D flight as the main element
(followers with their state on hover, their targets x_id, the leaders and their convex hull,
walls and obstacles) with a time slider at round times and play/pause, and under it four
linked time plots, each with its own legend and a marker at the slider's time: the
closest-pair margin, the containment error, the input against alpha, the filter's activity.

Decimated for display, never for the metrics: at most MAX_FRAMES frames of the 3-D view
(at round times) and MAX_SERIES_POINTS samples of each time plot (every k-th sample, the
closest-pair margin as its minimum over each k samples so that no dip is lost); positions
rounded to a millimetre.
"""

from __future__ import annotations

import html
import math

import numpy as np

from safehull.results.result import Result
from safehull.views.scene import hull_faces

#: Frames of the 3-D view at most (at round times; each labels its slider tick).
MAX_FRAMES = 100
#: Points of each time plot at most.
MAX_SERIES_POINTS = 1500
#: Follower markers drawn per frame at most (a larger team is shown by an even subset in
#: the 3-D view; the time plots cover every follower).
MAX_SHOWN_FOLLOWERS = 2000
#: The time plots: (row, col) of the figure's grid, title.
PANELS = (
    ((2, 1), "closest pair: ||Λ⁻¹x_ij|| − D_s (m)"),
    ((2, 2), "containment error ||x_i − x_id|| (m)"),
    ((3, 1), "input ||a_i||∞ (m/s²)"),
    ((3, 2), "filter: share of followers"),
)
#: Height of one run's figure, px: the 3-D view takes ~45 % of it.
FIGURE_HEIGHT = 1100


def _round(a, digits=3):
    return np.round(np.asarray(a, float), digits)


def _stride(samples: int, limit: int) -> int:
    return max(1, -(-samples // limit))


def round_step(span: float, count: int) -> float:
    """The smallest step of 1, 2, 2.5 or 5 times a power of ten that cuts ``span`` into at
    most ``count`` intervals (the slider's frames fall on round times: 0, 2.5, 5, ...)."""
    if not span > 0:
        return 1.0
    raw = span / max(1, count)
    power = 10.0 ** math.floor(math.log10(raw))
    for m in (1.0, 2.0, 2.5, 5.0, 10.0):
        if m * power >= raw * (1 - 1e-12):
            return m * power
    return 10.0 * power


def frame_samples(t: np.ndarray, limit: int = MAX_FRAMES) -> tuple[np.ndarray, list[str]]:
    """The samples of the slider's frames (those nearest to round times, the last sample
    always) and their labels (the round times, as few decimals as the step needs)."""
    t = np.asarray(t, float)
    if len(t) <= 1:
        return np.arange(len(t)), [f"{v:g}" for v in t]
    step = round_step(float(t[-1] - t[0]), limit - 1)
    decimals = len(f"{step:.10f}".rstrip("0").partition(".")[2])  # those of the step
    times = np.arange(math.ceil(t[0] / step - 1e-9), math.floor(t[-1] / step + 1e-9) + 1) * step
    at = np.clip(np.searchsorted(t, times), 0, len(t) - 1)
    before = np.clip(at - 1, 0, len(t) - 1)
    at = np.where(np.abs(t[before] - times) <= np.abs(t[at] - times), before, at)
    labels = [f"{v:.{decimals}f}" for v in times]
    if at[-1] != len(t) - 1:
        at, labels = np.append(at, len(t) - 1), [*labels, f"{t[-1]:.{decimals + 1}f}"]
    keep = np.concatenate([[True], np.diff(at) > 0])
    return at[keep], [label for label, k in zip(labels, keep, strict=True) if k]


def hull_mesh(points: np.ndarray) -> dict:
    """Mesh3d vertices and triangles of the convex hull of (M, 3) points, a flat hull (three
    leaders, a planar team) as its polygon; empty for a segment or a point."""
    pts = np.asarray(points, float)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    vertices, triangles = [], []
    for face in hull_faces(pts) if len(pts) else []:
        if len(face) < 3:
            continue
        base = len(vertices)
        vertices.extend(face)
        triangles += [(base, base + k, base + k + 1) for k in range(1, len(face) - 1)]
    if not triangles:
        return {"x": [], "y": [], "z": [], "i": [], "j": [], "k": []}
    v, s = _round(np.array(vertices)), np.array(triangles)
    return {"x": v[:, 0], "y": v[:, 1], "z": v[:, 2], "i": s[:, 0], "j": s[:, 1], "k": s[:, 2]}


def _barrier_traces(params: dict, lo: np.ndarray, hi: np.ndarray) -> list:
    import plotly.graph_objects as go

    from safehull.shapes import obstacle_surface

    traces = []
    for k, ob in enumerate(params.get("obstacles", [])):
        xs, ys, zs = obstacle_surface(ob, (lo[2], hi[2]), around=25)
        traces.append(go.Surface(x=_round(xs), y=_round(ys), z=_round(zs), showscale=False,
                                 opacity=0.5, colorscale=[[0, "#8c564b"], [1, "#8c564b"]],
                                 name="obstacles", hoverinfo="name",
                                 showlegend=k == 0, legendgroup="obstacles"))  # fmt: skip
    for k, wall in enumerate(params.get("walls", [])):
        if "start" in wall:
            (x0, y0), (x1, y1) = wall["start"], wall["end"]
            xs, ys = [[x0, x1], [x0, x1]], [[y0, y1], [y0, y1]]
            zs = [[lo[2], lo[2]], [hi[2], hi[2]]]
        else:
            n, off = np.asarray(wall["normal"], float), float(wall["offset_m"])
            axis = int(np.argmax(np.abs(n)))  # solve n . x = off for that axis on a grid
            others = [a for a in range(3) if a != axis]
            g0, g1 = np.meshgrid([lo[others[0]], hi[others[0]]], [lo[others[1]], hi[others[1]]])
            grid = {others[0]: g0, others[1]: g1}
            grid[axis] = (off - n[others[0]] * g0 - n[others[1]] * g1) / n[axis]
            xs, ys, zs = grid[0], grid[1], grid[2]
        traces.append(go.Surface(x=xs, y=ys, z=zs, showscale=False, opacity=0.45,
                                 colorscale=[[0, "#444"], [1, "#444"]], name="walls",
                                 hoverinfo="name", showlegend=k == 0,
                                 legendgroup="walls"))  # fmt: skip
    return traces


def _series(result: Result, t, x, xd, margin, modified, infeasible, k: int):
    """The four panels' curves: (panel, [(name, y, colour, dash)])."""
    accel = np.asarray(result["u"] if result.params.get("input_form") == "literal"
                       else result["a"], float)  # fmt: skip
    samples = len(t)
    alpha = float(np.max(result.params.get("alpha", [np.nan])))
    with np.errstate(invalid="ignore"):
        closest = np.where(np.isfinite(margin), margin, np.inf).min(axis=1)
        blocks = -(-samples // k)
        padded = np.full(blocks * k, np.inf)
        padded[:samples] = closest
        closest_blocks = padded.reshape(blocks, k).min(axis=1)
        error = np.linalg.norm(x - xd, axis=-1)
        input_norm = np.abs(accel).max(axis=-1)
    ends = np.full(len(t[::k]), 1.0)
    closest_shown = np.where(np.isfinite(closest_blocks), closest_blocks, None)
    return [
        (0, [("closest pair", closest_shown, "#d62728", None),
             ("unsafe below 0", 0.0 * ends, "black", "dash")]),
        (1, [("largest", error.max(axis=1)[::k], "#d62728", None),
             ("median", np.median(error, axis=1)[::k], "#1f77b4", None)]),
        (2, [("largest", input_norm.max(axis=1)[::k], "#d62728", None),
             ("median", np.median(input_norm, axis=1)[::k], "#1f77b4", None)]
            + ([("bound α", alpha * ends, "black", "dash")] if np.isfinite(alpha) else [])),
        (3, [("modified", modified.mean(axis=1)[::k], "#ff7f0e", None),
             ("infeasible", infeasible.mean(axis=1)[::k], "#7f7f7f", None)]),
    ]  # fmt: skip


def run_figure(result: Result, title: str) -> dict:
    """The Plotly figure of one run, as a figure dict ("data", "layout", "frames"): the
    3-D flight with its slider above the linked time plots (see the module docstring)."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    t = np.asarray(result["t"], float)
    x = np.asarray(result["x"], float)
    v = np.asarray(result["v"], float)
    xd = np.asarray(result["x_desired"], float)
    p = np.asarray(result["leader_p"], float)
    margin = np.asarray(result["pair_margin"], float)
    nearest = np.asarray(result["nearest_follower"])
    modified = np.asarray(result["qp_modified"], bool)
    infeasible = np.asarray(result["qp_infeasible"], bool)
    samples, n = x.shape[:2]
    shown = np.arange(0, n, _stride(n, MAX_SHOWN_FOLLOWERS))

    fig = make_subplots(
        rows=3, cols=2, row_heights=[0.6, 0.2, 0.2], horizontal_spacing=0.08,
        vertical_spacing=0.11,
        specs=[[{"type": "scene", "colspan": 2}, None], [{"type": "xy"}, {"type": "xy"}],
               [{"type": "xy"}, {"type": "xy"}]],
        subplot_titles=("", *(name for _, name in PANELS)),
    )  # fmt: skip
    k = _stride(samples, MAX_SERIES_POINTS)
    ts = _round(t[::k], 4)
    ranges = []
    for panel, curves in _series(result, t, x, xd, margin, modified, infeasible, k):
        (row, col), _ = PANELS[panel]
        finite = [np.asarray([c for c in y if c is not None], float) for _, y, _, _ in curves]
        lo = min((float(np.min(f)) for f in finite if f.size), default=0.0)
        hi = max((float(np.max(f)) for f in finite if f.size), default=1.0)
        ranges.append((lo, hi if hi > lo else lo + 1.0))
        for name, y, color, dash in curves:
            fig.add_trace(
                go.Scatter(
                    x=ts,
                    y=[None if c is None else round(float(c), 5) for c in y],
                    mode="lines",
                    name=name,
                    line={"color": color, "width": 1.2, "dash": dash},
                    legend=f"legend{panel + 2}",
                    hovertemplate=f"{name}: %{{y}}<extra>t = %{{x}} s</extra>",
                ),
                row=row,
                col=col,
            )
        fig.update_xaxes(title_text="t (s)", title_standoff=4, row=row, col=col)

    # The 3-D view's static parts: paths (decimated), walls and obstacles.
    finite_x = x[np.all(np.isfinite(x), axis=-1)]
    lo = np.minimum(finite_x.min(axis=0) if finite_x.size else np.zeros(3),
                    p.reshape(-1, 3).min(axis=0)) - 0.5  # fmt: skip
    hi = np.maximum(finite_x.max(axis=0) if finite_x.size else np.zeros(3),
                    p.reshape(-1, 3).max(axis=0)) + 0.5  # fmt: skip
    path_step = _stride(samples, 300)
    trail = x[::path_step][:, shown]
    nan_row = np.full((1, len(shown), 3), np.nan)
    joined = np.concatenate([trail, nan_row], axis=0).transpose(1, 0, 2).reshape(-1, 3)
    fig.add_trace(go.Scatter3d(x=_round(joined[:, 0], 2), y=_round(joined[:, 1], 2),
                               z=_round(joined[:, 2], 2), mode="lines", name="paths",
                               line={"color": "rgba(90,90,90,0.5)", "width": 2},
                               hoverinfo="skip"), row=1, col=1)  # fmt: skip
    for trace in _barrier_traces(result.params, lo, hi):
        fig.add_trace(trace, row=1, col=1)

    # The animated parts, first at t[0]: hull, leaders, targets, followers, time markers.
    frames_at, labels = frame_samples(t)
    animated_start = len(fig.data)

    def animated(s):
        followers = x[s, shown]
        hover = np.column_stack([shown + 1, _round(np.linalg.norm(v[s, shown], axis=1)),
                                 _round(margin[s, shown]), nearest[s, shown],
                                 modified[s, shown].astype(int)])  # fmt: skip
        # Plain dicts: a frame's traces are not validated one by one (graph_objs took
        # ~0.7 s for the 120 frames of a paper run); the first frame's are, once.
        out = [
            {"type": "mesh3d", **hull_mesh(p[s]), "color": "#1f77b4", "opacity": 0.25,
             "flatshading": True, "name": "leaders' hull", "hoverinfo": "skip",
             "showlegend": True},
            {"type": "scatter3d", "x": _round(p[s, :, 0]), "y": _round(p[s, :, 1]),
             "z": _round(p[s, :, 2]), "mode": "markers", "name": "leaders",
             "marker": {"symbol": "diamond", "size": 6, "color": "black"}},
            {"type": "scatter3d", "x": _round(xd[s, shown, 0]), "y": _round(xd[s, shown, 1]),
             "z": _round(xd[s, shown, 2]), "mode": "markers", "name": "targets x_id",
             "marker": {"symbol": "cross", "size": 2.5, "color": "#2ca02c"},
             "hoverinfo": "skip"},
            {"type": "scatter3d", "x": _round(followers[:, 0]), "y": _round(followers[:, 1]),
             "z": _round(followers[:, 2]), "mode": "markers", "name": "followers",
             "customdata": hover,
             "marker": {"size": 5 if len(shown) <= 50 else 2, "color": shown + 1,
                        "colorscale": "Viridis"},
             "hovertemplate": "follower %{customdata[0]}<br>x = (%{x}, %{y}, %{z}) m"
             "<br>|v| = %{customdata[1]} m/s<br>nearest follower "
             "%{customdata[3]}: margin %{customdata[2]} m<br>filter changed "
             "the command: %{customdata[4]}<extra></extra>"},
        ]  # fmt: skip
        for panel in range(len(PANELS)):
            y0, y1 = ranges[panel]
            out.append({"type": "scatter", "x": [t[s], t[s]], "y": [y0, y1], "mode": "lines",
                        "showlegend": False, "line": {"color": "black", "width": 1},
                        "hoverinfo": "skip"})  # fmt: skip
        return out

    first = animated(frames_at[0])
    for trace in first[:4]:
        fig.add_trace(trace, row=1, col=1)
    for panel, trace in enumerate(first[4:]):
        (row, col), _ = PANELS[panel]
        fig.add_trace(trace, row=row, col=col)
    indices = list(range(animated_start, animated_start + len(first)))
    frames = [{"data": animated(s), "traces": indices, "name": label}
              for s, label in zip(frames_at, labels, strict=True)]  # fmt: skip
    _layout(fig, title, lo, hi, frames)
    spec = fig.to_dict()
    spec["frames"] = frames
    return spec


def _layout(fig, title: str, lo, hi, frames) -> None:
    # True proportions, but no axis shorter than a third of the longest (a flat team).
    extent = np.maximum(hi - lo, 1e-9)
    extent = np.maximum(extent, extent.max() / 3.0) / extent.max()
    aspect = {"x": float(extent[0]), "y": float(extent[1]), "z": float(extent[2])}
    step_args = {"mode": "immediate", "frame": {"duration": 0, "redraw": True},
                 "transition": {"duration": 0}}  # fmt: skip
    scene_bottom = fig.layout.scene.domain.y[0]
    legends = {}
    for panel, ((row, col), _) in enumerate(PANELS):
        axis = fig.get_subplot(row, col)
        legends[f"legend{panel + 2}"] = {
            "x": axis.xaxis.domain[1], "y": axis.yaxis.domain[1], "xanchor": "right",
            "yanchor": "top", "bgcolor": "rgba(255,255,255,0.75)", "font": {"size": 10},
            "orientation": "h"}  # fmt: skip
    fig.update_layout(
        title={"text": html.escape(title), "x": 0.01},
        height=FIGURE_HEIGHT, margin={"l": 60, "r": 20, "t": 50, "b": 40},
        legend={"x": 0.0, "y": 1.0, "bgcolor": "rgba(255,255,255,0.75)"}, **legends,
        scene={"aspectmode": "manual", "aspectratio": aspect, "xaxis_title": "x (m)",
               "yaxis_title": "y (m)", "zaxis_title": "z (m)",
               "camera": {"eye": {"x": 0.75, "y": -0.9, "z": 0.5}},
               "xaxis_range": [lo[0], hi[0]], "yaxis_range": [lo[1], hi[1]],
               "zaxis_range": [lo[2], hi[2]]},
        updatemenus=[{
            "type": "buttons", "direction": "left", "x": 0.0, "y": scene_bottom - 0.004,
            "xanchor": "left", "yanchor": "top",
            "buttons": [
                {"label": "play", "method": "animate",
                 "args": [None, {"mode": "immediate", "fromcurrent": True,
                                 "frame": {"duration": 80, "redraw": True},
                                 "transition": {"duration": 0}}]},
                {"label": "pause", "method": "animate", "args": [[None], step_args]},
            ],
        }],
        sliders=[{
            "active": 0, "x": 0.12, "len": 0.88, "y": scene_bottom - 0.004, "yanchor": "top",
            "currentvalue": {"prefix": "t = ", "suffix": " s"}, "font": {"size": 9},
            "steps": [{"label": f["name"], "method": "animate",
                       "args": [[f["name"]], step_args]} for f in frames],
        }],
    )  # fmt: skip
