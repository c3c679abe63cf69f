"""What the report says first about safety: per run, the margins it lost (or that it kept
them all), and its infeasible periods with what conflicted in each (sim.infeasibility)."""

from __future__ import annotations

import html
from collections.abc import Sequence

from safehull.metrics.infeasibility import LISTED_EVENTS, conflict_text
from safehull.metrics.safety import describe_loss

#: Infeasible periods shown per run (metrics.json lists more; all are counted).
SHOWN_EVENTS = 25


def safety_lines(results: Sequence, labels: Sequence[str]) -> str:
    """Per run: which margins it lost and when (status unsafe), or that it kept them all."""
    out = []
    for result, label in zip(results, labels, strict=True):
        losses = result.metrics.get("safety_lost") or []
        name = html.escape(label)
        status = html.escape(str(result.metrics.get("status", "?")))
        if not losses:
            out.append(f'<p class="kept" data-safety="kept">{name}: every safety margin kept '
                       f"(status {status})</p>")  # fmt: skip
        for loss in losses:
            out.append(f'<p class="lost" data-safety="lost">{name}: '
                       f"{html.escape(describe_loss(loss))}</p>")  # fmt: skip
    return "".join(out)


def infeasible_tables(results: Sequence, labels: Sequence[str]) -> str:
    """Per run with infeasible periods: a table of the first SHOWN_EVENTS (follower, time,
    ticks, largest slack, whether the walls and obstacles were kept, what conflicted)."""
    out = []
    for result, label in zip(results, labels, strict=True):
        m = result.metrics
        periods = m.get("infeasible_periods") or 0
        events = (m.get("infeasible_events") or [])[:SHOWN_EVENTS]
        if not periods:
            continue
        head = ("follower", "from (s)", "to (s)", "ticks", "largest slack (m/s²)",
                "walls and obstacles kept", "conflicting rows")  # fmt: skip
        rows = "".join(
            "<tr>" + "".join(f"<td>{html.escape(str(v))}</td>" for v in (
                e["follower"], f"{e['start_s']:.3f}", f"{e['end_s']:.3f}", e["ticks"],
                f"{e['max_slack_m_s2']:.3g}", "yes" if e["walls_obstacles_kept"] else "no",
                conflict_text(e))) + "</tr>"
            for e in events
        )  # fmt: skip
        more = periods - len(events)
        tail = (
            f"<p>… and {more} more (metrics.json lists up to {LISTED_EVENTS}).</p>"
            if more > 0
            else ""
        )
        out.append(
            f'<h3 data-infeasible="{periods}">{html.escape(label)}: {periods} infeasible '
            "periods</h3><table><tr>" + "".join(f"<th>{h}</th>" for h in head) + "</tr>"
            + rows + "</table>" + tail
        )  # fmt: skip
    return "".join(out)
