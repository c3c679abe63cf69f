"""An interactive report of one run, or two side by side: one self-contained HTML file.

``safehull report RUN [RUN_B] --out report.html`` writes a page that opens with no network
(Plotly's JavaScript is embedded once): for each run a 3-D view of the flight with a time
slider and play/pause (followers with their state on hover, their targets x_id, the
leaders and their convex hull, walls and obstacles), and beside it the closest-pair
margin, the containment error, the input against alpha and the filter's activity over
time, each with a marker at the slider's time; the metrics table; the resolved scenario.

Decimated for display, never for the metrics: at most MAX_FRAMES frames of the 3-D view
(evenly spaced samples) and MAX_SERIES_POINTS samples of each time plot (every k-th
sample, the closest-pair margin as its minimum over each k samples so that no dip is
lost); positions rounded to a millimetre. A 100 s, 20-follower run's page is ~6 MB,
most of it Plotly's JavaScript.
"""

from __future__ import annotations

import html
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from safehull.atomic import write_text_atomic
from safehull.results.result import Result
from safehull.views.report_safety import infeasible_tables, safety_lines

#: Frames of the 3-D view at most (evenly spaced in time).
MAX_FRAMES = 120
#: Points of each time plot at most.
MAX_SERIES_POINTS = 1500
#: Follower markers drawn per frame at most (a larger team is shown by an even subset in
#: the 3-D view; the time plots cover every follower).
MAX_SHOWN_FOLLOWERS = 2000


def _round(a, digits=3):
    return np.round(np.asarray(a, float), digits)


def _stride(samples: int, limit: int) -> int:
    return max(1, -(-samples // limit))


def _hull_mesh(points: np.ndarray) -> dict:
    """Mesh3d vertices and triangles of the convex hull of (M, 3) points (empty for a
    degenerate hull, which the leader markers and outline show)."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        hull = ConvexHull(points)
    except (QhullError, ValueError):
        return {"x": [], "y": [], "z": [], "i": [], "j": [], "k": []}
    s = hull.simplices
    p = _round(points)
    return {"x": p[:, 0], "y": p[:, 1], "z": p[:, 2], "i": s[:, 0], "j": s[:, 1], "k": s[:, 2]}


def _obstacle_traces(params: dict, lo: np.ndarray, hi: np.ndarray) -> list:
    import plotly.graph_objects as go

    from safehull.shapes import obstacle_surface

    traces = []
    for k, ob in enumerate(params.get("obstacles", [])):
        xs, ys, zs = obstacle_surface(ob, (lo[2], hi[2]), around=25)
        traces.append(go.Surface(x=_round(xs), y=_round(ys), z=_round(zs), showscale=False,
                                 opacity=0.35, colorscale=[[0, "gray"], [1, "gray"]],
                                 name=f"obstacle {k + 1}", hoverinfo="name",
                                 showlegend=k == 0, legendgroup="obstacles"))  # fmt: skip
    for k, wall in enumerate(params.get("walls", [])):
        if "start" in wall:
            (x0, y0), (x1, y1) = wall["start"], wall["end"]
            xs = [[x0, x1], [x0, x1]]
            ys = [[y0, y1], [y0, y1]]
            zs = [[lo[2], lo[2]], [hi[2], hi[2]]]
        else:
            n, off = np.asarray(wall["normal"], float), float(wall["offset_m"])
            axis = int(np.argmax(np.abs(n)))  # solve n . x = off for that axis on a grid
            others = [a for a in range(3) if a != axis]
            g0, g1 = np.meshgrid([lo[others[0]], hi[others[0]]], [lo[others[1]], hi[others[1]]])
            grid = {others[0]: g0, others[1]: g1}
            grid[axis] = (off - n[others[0]] * g0 - n[others[1]] * g1) / n[axis]
            xs, ys, zs = grid[0], grid[1], grid[2]
        traces.append(
            go.Surface(
                x=xs,
                y=ys,
                z=zs,
                showscale=False,
                opacity=0.3,
                colorscale=[[0, "black"], [1, "black"]],
                name=f"wall {k + 1}",
                hoverinfo="name",
                showlegend=k == 0,
                legendgroup="walls",
            )
        )
    return traces


def run_figure(result: Result, title: str) -> dict:
    """The Plotly figure of one run, as a figure dict ("data", "layout", "frames"): the
    3-D flight with its slider and the linked time plots (see the module docstring)."""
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
    accel = np.asarray(result["u"] if result.params.get("input_form") == "literal"
                       else result["a"], float)  # fmt: skip
    samples, n = x.shape[:2]
    alpha = float(np.max(result.params.get("alpha", [np.nan])))
    shown = np.arange(0, n, _stride(n, MAX_SHOWN_FOLLOWERS))

    fig = make_subplots(
        rows=4, cols=2, column_widths=[0.58, 0.42], horizontal_spacing=0.06,
        vertical_spacing=0.06, shared_xaxes=True,
        specs=[[{"type": "scene", "rowspan": 4}, {"type": "xy"}], [None, {"type": "xy"}],
               [None, {"type": "xy"}], [None, {"type": "xy"}]],
        subplot_titles=("", "closest pair: ||Λ⁻¹x_ij|| − D_s (m)", "containment error (m)",
                        "input ||a_i||∞ (m/s²)", "filter: share of followers"),
    )  # fmt: skip

    # Time plots (every k-th sample; the margin's minimum over each block).
    k = _stride(samples, MAX_SERIES_POINTS)
    ts = t[::k]
    with np.errstate(invalid="ignore"):
        closest = np.where(np.isfinite(margin), margin, np.inf).min(axis=1)
        blocks = -(-samples // k)
        padded = np.full(blocks * k, np.inf)
        padded[:samples] = closest
        closest_blocks = padded.reshape(blocks, k).min(axis=1)
        error = np.linalg.norm(x - xd, axis=-1)
        input_norm = np.abs(accel).max(axis=-1)
    series = [
        (1, [("closest pair", np.where(np.isfinite(closest_blocks), closest_blocks, None),
              "#d62728")], 0.0),
        (2, [("largest", error.max(axis=1)[::k], "#d62728"),
             ("median", np.median(error, axis=1)[::k], "#1f77b4")], None),
        (3, [("largest", input_norm.max(axis=1)[::k], "#d62728"),
             ("median", np.median(input_norm, axis=1)[::k], "#1f77b4")], alpha),
        (4, [("modified", modified.mean(axis=1)[::k], "#ff7f0e"),
             ("infeasible", infeasible.mean(axis=1)[::k], "#7f7f7f")], None),
    ]  # fmt: skip
    ranges = []
    for row, curves, reference in series:
        finite = [np.asarray([c for c in y if c is not None], float) for _, y, _ in curves]
        lo = min((float(np.min(f)) for f in finite if f.size), default=0.0)
        hi = max((float(np.max(f)) for f in finite if f.size), default=1.0)
        if reference is not None and np.isfinite(reference):
            lo, hi = min(lo, reference), max(hi, reference)
            fig.add_hline(y=reference, line_dash="dash", line_color="black", line_width=1,
                          row=row + 0, col=2)  # fmt: skip
        ranges.append((lo, hi if hi > lo else lo + 1.0))
        for name, y, color in curves:
            fig.add_trace(go.Scatter(x=_round(ts, 4), y=[None if c is None else round(float(c), 5)
                                                         for c in y],
                                     mode="lines", name=name, line={"color": color, "width": 1.2},
                                     showlegend=False, hovertemplate=f"{name}: %{{y}}<extra>t = "
                                     "%{x} s</extra>"), row=row, col=2)  # fmt: skip

    # The 3-D view's static parts: paths (decimated), walls and obstacles.
    lo = (np.minimum(x.reshape(-1, 3).min(axis=0), p.reshape(-1, 3).min(axis=0)) - 0.5).tolist()
    hi = (np.maximum(x.reshape(-1, 3).max(axis=0), p.reshape(-1, 3).max(axis=0)) + 0.5).tolist()
    lo, hi = np.array(lo), np.array(hi)
    path_step = _stride(samples, 300)
    trail = x[::path_step][:, shown]
    nan_row = np.full((1, len(shown), 3), np.nan)
    joined = np.concatenate([trail, nan_row], axis=0).transpose(1, 0, 2).reshape(-1, 3)
    fig.add_trace(go.Scatter3d(x=_round(joined[:, 0], 2), y=_round(joined[:, 1], 2),
                               z=_round(joined[:, 2], 2), mode="lines", name="paths",
                               line={"color": "rgba(90,90,90,0.6)", "width": 2},
                               hoverinfo="skip"), row=1, col=1)  # fmt: skip
    for trace in _obstacle_traces(result.params, lo, hi):
        fig.add_trace(trace, row=1, col=1)

    # The animated parts, first at t[0]: hull, leaders, targets, followers, time markers.
    frames_at = np.unique(np.linspace(0, samples - 1, min(MAX_FRAMES, samples)).round()
                          .astype(int))  # fmt: skip
    animated_start = len(fig.data)

    def animated(s):
        mesh = _hull_mesh(p[s])
        followers = x[s, shown]
        hover = np.column_stack([shown + 1, _round(np.linalg.norm(v[s, shown], axis=1)),
                                 _round(margin[s, shown]), nearest[s, shown],
                                 modified[s, shown].astype(int)])  # fmt: skip
        # Plain dicts: a frame's traces are not validated one by one (graph_objs took
        # ~0.7 s for the 120 frames of a paper run); the first frame's are, once.
        out = [
            {"type": "mesh3d", **mesh, "color": "gray", "opacity": 0.15,
             "name": "leaders' hull", "hoverinfo": "skip", "showlegend": True},
            {"type": "scatter3d", "x": _round(p[s, :, 0]), "y": _round(p[s, :, 1]),
             "z": _round(p[s, :, 2]), "mode": "markers", "name": "leaders",
             "marker": {"symbol": "diamond", "size": 5, "color": "black"}},
            {"type": "scatter3d", "x": _round(xd[s, shown, 0]), "y": _round(xd[s, shown, 1]),
             "z": _round(xd[s, shown, 2]), "mode": "markers", "name": "targets x_id",
             "marker": {"symbol": "cross", "size": 2.5, "color": "#2ca02c"},
             "hoverinfo": "skip"},
            {"type": "scatter3d", "x": _round(followers[:, 0]), "y": _round(followers[:, 1]),
             "z": _round(followers[:, 2]), "mode": "markers", "name": "followers",
             "customdata": hover,
             "marker": {"size": 4 if len(shown) <= 50 else 2, "color": shown + 1,
                        "colorscale": "Viridis"},
             "hovertemplate": "follower %{customdata[0]}<br>x = (%{x}, %{y}, %{z}) m"
             "<br>|v| = %{customdata[1]} m/s<br>nearest follower "
             "%{customdata[3]}: margin %{customdata[2]} m<br>filter changed "
             "the command: %{customdata[4]}<extra></extra>"},
        ]  # fmt: skip
        for row in range(4):
            y0, y1 = ranges[row]
            out.append({"type": "scatter", "x": [t[s], t[s]], "y": [y0, y1], "mode": "lines",
                        "showlegend": False, "line": {"color": "black", "width": 1},
                        "hoverinfo": "skip"})  # fmt: skip
        return out

    first = animated(frames_at[0])
    for trace in first[:4]:
        fig.add_trace(trace, row=1, col=1)
    for row, trace in enumerate(first[4:]):
        fig.add_trace(trace, row=row + 1, col=2)
    indices = list(range(animated_start, animated_start + len(first)))
    frames = [{"data": animated(s), "traces": indices, "name": f"{t[s]:.2f}"}
              for s in frames_at]  # fmt: skip

    # True proportions, but no axis shorter than a third of the longest (a flat team).
    extent = np.maximum(hi - lo, 1e-9)
    extent = np.maximum(extent, extent.max() / 3.0) / extent.max()
    aspect = {"x": float(extent[0]), "y": float(extent[1]), "z": float(extent[2])}
    step_args = {"mode": "immediate", "frame": {"duration": 0, "redraw": True},
                 "transition": {"duration": 0}}  # fmt: skip
    fig.update_layout(
        title={"text": html.escape(title), "x": 0.01},
        height=720, margin={"l": 10, "r": 10, "t": 60, "b": 10},
        legend={"x": 0.0, "y": 1.0, "bgcolor": "rgba(255,255,255,0.7)"},
        scene={"aspectmode": "manual", "aspectratio": aspect, "xaxis_title": "x (m)",
               "yaxis_title": "y (m)", "zaxis_title": "z (m)",
               "camera": {"eye": {"x": 1.3, "y": -1.5, "z": 0.9}},
               "xaxis_range": [lo[0], hi[0]], "yaxis_range": [lo[1], hi[1]],
               "zaxis_range": [lo[2], hi[2]]},
        updatemenus=[{
            "type": "buttons", "direction": "left", "x": 0.0, "y": -0.02, "xanchor": "left",
            "buttons": [
                {"label": "play", "method": "animate",
                 "args": [None, {"mode": "immediate", "fromcurrent": True,
                                 "frame": {"duration": 80, "redraw": True},
                                 "transition": {"duration": 0}}]},
                {"label": "pause", "method": "animate", "args": [[None], step_args]},
            ],
        }],
        sliders=[{
            "active": 0, "x": 0.1, "len": 0.45, "y": -0.02, "currentvalue": {"prefix": "t = ",
                                                                              "suffix": " s"},
            "steps": [{"label": f["name"], "method": "animate",
                       "args": [[f["name"]], step_args]} for f in frames],
        }],
    )  # fmt: skip
    fig.update_xaxes(title_text="t (s)", row=4, col=2)
    spec = fig.to_dict()
    spec["frames"] = frames
    return spec


def _metrics_table(results: Sequence[Result], labels: Sequence[str]) -> str:
    keys: list[str] = []
    for r in results:
        # The event list has its own table (views.report_safety).
        keys += [k for k in r.metrics if k not in keys and k != "infeasible_events"]

    def cell(value) -> str:
        if isinstance(value, float):
            return f"{value:.6g}"
        if isinstance(value, list):
            text = ", ".join(cell(v) for v in value[:8])
            return f"[{text}{', …' if len(value) > 8 else ''}]"
        return "—" if value is None else str(value)

    head = "".join(f"<th>{html.escape(label)}</th>" for label in labels)
    rows = "".join(
        f"<tr><td>{html.escape(k)}</td>"
        + "".join(f"<td>{html.escape(cell(r.metrics.get(k)))}</td>" for r in results)
        + "</tr>"
        for k in keys
    )
    return f"<table><tr><th>metric</th>{head}</tr>{rows}</table>"


PAGE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title>
<style>
body {{ font-family: sans-serif; margin: 1em; color: #222; }}
.runs {{ display: flex; flex-wrap: wrap; gap: 1em; }}
.run {{ flex: 1 1 640px; min-width: 640px; }}
table {{ border-collapse: collapse; font-size: 12px; }}
td, th {{ border: 1px solid #ccc; padding: 2px 6px; text-align: left; vertical-align: top; }}
pre {{ background: #f6f6f6; padding: 0.5em; font-size: 11px; max-height: 30em; overflow: auto; }}
.lost {{ color: #b00020; font-weight: bold; }} .kept {{ color: #1b5e20; }}
</style>
<script type="text/javascript">{plotly_js}</script>
</head><body>
<h1>{title}</h1>
{safety}
<div class="runs">{runs}</div>
<h2>Metrics</h2>
{table}
<h2>Resolved scenarios</h2>
{scenarios}
<p style="font-size: 11px">Written by safehull {version}. Display decimated (at most
{frames} frames, {points} points per curve); the metrics use every sample.</p>
</body></html>
"""


def report_html(results: Sequence[Result], labels: Sequence[str] | None = None) -> str:
    """The report page of one or more runs (side by side), as a string."""
    import plotly.io as pio
    from plotly.offline import get_plotlyjs

    from safehull._version import __version__

    labels = list(labels or [r.scenario_name for r in results])
    runs, scenarios = [], []
    for index, (result, label) in enumerate(zip(results, labels, strict=True)):
        fig = run_figure(result, f"{label}: {result.metrics.get('status', '?')}")
        div = pio.to_html(fig, validate=False, full_html=False, include_plotlyjs=False,
                          div_id=f"run{index}", auto_play=False,
                          config={"responsive": True})  # fmt: skip
        runs.append(f'<div class="run">{div}</div>')
        scenarios.append(f"<h3>{html.escape(label)}</h3><pre>"
                         f"{html.escape(result.scenario_text)}</pre>")  # fmt: skip
    title = "safehull report: " + " vs ".join(labels)
    return PAGE.format(
        title=html.escape(title), plotly_js=get_plotlyjs(), runs="".join(runs),
        table=_metrics_table(results, labels), scenarios="".join(scenarios),
        safety=safety_lines(results, labels) + infeasible_tables(results, labels),
        version=html.escape(__version__), frames=MAX_FRAMES, points=MAX_SERIES_POINTS,
    )  # fmt: skip


def write_report(results: Sequence[Result], out: str | Path,
                 labels: Sequence[str] | None = None) -> Path:  # fmt: skip
    """Write the report page atomically to ``out``; returns its path. A diverged run's
    overflowing samples are drawn as they are: numpy's warnings about them stay here."""
    out = Path(out)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        page = report_html(results, labels)
    write_text_atomic(out, page)
    return out
