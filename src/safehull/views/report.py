"""An interactive report of one run, or two: one self-contained HTML file.

``safehull report RUN [RUN_B] --out report.html`` writes a page that opens with no network
(Plotly's JavaScript is embedded once): a status banner per run (safe; unsafe, with the
first lost margin; interrupted; diverged), then each run's figure (:mod:`.report_figure`:
the 3-D flight with a time slider above four linked time plots), one run above the other,
each the page's width; the infeasible periods; the metrics in groups with their units; the
resolved scenarios. A 100 s, 20-follower run's page is ~6 MB, most of it Plotly's
JavaScript.
"""

from __future__ import annotations

import html
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from safehull.atomic import write_text_atomic
from safehull.results.result import Result
from safehull.views.report_figure import MAX_FRAMES, MAX_SERIES_POINTS, run_figure
from safehull.views.report_metrics import metrics_tables
from safehull.views.report_safety import infeasible_tables, safety_lines, status_banner

PAGE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title>
<style>
body {{ font-family: sans-serif; margin: 1em; color: #222; }}
.runs {{ display: flex; flex-direction: column; gap: 1.5em; }}
.run {{ width: 100%; }}
.banner {{ padding: 0.5em 0.8em; border-radius: 4px; font-weight: bold; margin: 0.3em 0; }}
.banner.safe {{ background: #e8f5e9; color: #1b5e20; border-left: 6px solid #2e7d32; }}
.banner.unsafe, .banner.diverged {{ background: #fdecea; color: #b00020;
  border-left: 6px solid #b00020; }}
.banner.interrupted, .banner.aborted {{ background: #fff8e1; color: #8a5a00;
  border-left: 6px solid #f9a825; }}
.groups {{ display: flex; flex-wrap: wrap; gap: 1.5em; align-items: flex-start; }}
table {{ border-collapse: collapse; font-size: 12px; }}
td, th {{ border: 1px solid #ccc; padding: 2px 6px; text-align: left; vertical-align: top; }}
pre {{ background: #f6f6f6; padding: 0.5em; font-size: 11px; max-height: 30em; overflow: auto; }}
.lost {{ color: #b00020; font-weight: bold; }} .kept {{ color: #1b5e20; }}
</style>
<script type="text/javascript">{plotly_js}</script>
</head><body>
<h1>{title}</h1>
{banners}
{safety}
<div class="runs">{runs}</div>
{infeasible}
<h2>Metrics</h2>
<div class="groups">{table}</div>
<h2>Resolved scenarios</h2>
{scenarios}
<p style="font-size: 11px">Written by safehull {version}. Display decimated (at most
{frames} frames, {points} points per curve); the metrics use every sample.</p>
</body></html>
"""


def report_html(results: Sequence[Result], labels: Sequence[str] | None = None) -> str:
    """The report page of one or more runs (one above the other), as a string."""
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
        runs.append(f'<div class="run" data-run="{index}">{div}</div>')
        scenarios.append(f"<h3>{html.escape(label)}</h3><pre>"
                         f"{html.escape(result.scenario_text)}</pre>")  # fmt: skip
    title = "safehull report: " + " vs ".join(labels)
    return PAGE.format(
        title=html.escape(title), plotly_js=get_plotlyjs(), runs="".join(runs),
        table=metrics_tables(results, labels), scenarios="".join(scenarios),
        banners="".join(status_banner(r, label) for r, label in zip(results, labels, strict=True)),
        safety=safety_lines(results, labels), infeasible=infeasible_tables(results, labels),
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
