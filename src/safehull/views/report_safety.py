"""What the report says first about safety: per run, the margins it lost (or that it kept
them all), and its infeasible periods with what conflicted in each (sim.infeasibility)."""

from __future__ import annotations

import html
from collections.abc import Sequence

from safehull.metrics.infeasibility import LISTED_EVENTS, conflict_text
from safehull.metrics.safety import describe_loss

#: Infeasible periods shown per run (metrics.json lists more; all are counted).
SHOWN_EVENTS = 25


def status_banner(result, label: str) -> str:
    """A run's status in one line at the top of the page: safe, unsafe (the first lost
    margin), interrupted or diverged (when), aborted (why)."""
    m = result.metrics
    status = str(m.get("status", "?"))
    name = html.escape(label)
    losses = m.get("safety_lost") or []
    if status == "unsafe" and losses:
        text = f"UNSAFE: {describe_loss(losses[0])}"  # safety_losses: the first one first
    elif status == "interrupted":
        text = f"INTERRUPTED at t = {m.get('interrupted_at_s', 0.0):.3f} s: the samples so far"
    elif status == "diverged":
        text = f"DIVERGED at t = {m.get('diverged_at_s', 0.0):.3f} s (non-finite state)"
    elif status == "aborted":
        text = f"ABORTED: {m.get('abort_reason') or 'see the events'}"
    elif status == "ok":
        text = "SAFE: every safety margin kept"
    else:
        text = status.upper()
    kind = status if status in ("unsafe", "interrupted", "diverged", "aborted") else "safe"
    return (f'<div class="banner {kind}" data-status="{html.escape(status)}">{name}: '
            f"{html.escape(text)}</div>")  # fmt: skip


def safety_lines(results: Sequence, labels: Sequence[str]) -> str:
    """Per run that lost any: each margin it lost, when and how deep (the banner above
    names the first; a run that kept them all has only its banner)."""
    out = []
    for result, label in zip(results, labels, strict=True):
        losses = result.metrics.get("safety_lost") or []
        name = html.escape(label)
        if not losses:  # the banner says it
            continue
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
