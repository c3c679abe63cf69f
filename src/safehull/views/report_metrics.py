"""The report's metrics: metrics.json's keys in groups (safety, containment, observers,
filter, cost, the run), each a table with a unit column, one value column per run."""

from __future__ import annotations

import html
from collections.abc import Sequence

#: Group -> the prefixes (or whole keys) of the metrics it holds, first match wins.
GROUPS = (
    ("safety", ("status", "safety_", "min_safety", "min_wall", "min_obstacle", "first_",
                "collision", "max_input_violation", "unsafe_allowed", "deadlock", "stalled",
                "unreachable", "input_form")),
    ("containment", ("containment_", "hull_distance", "transient")),
    ("observers", ("fto_", "eso_", "disturbance_", "leader_accel", "r_bar")),
    ("filter", ("qp_", "infeasible_", "sensing_", "message_age", "stale_")),
    ("cost", ("wall_time", "compile_time", "realtime", "time_per_", "steps",
              "simulated_time")),
)  # fmt: skip

#: Keys shown elsewhere on the page (their own table or the banner).
NOT_TABULATED = ("infeasible_events", "safety_lost", "warnings")

#: Unit by key ending, longest first; exact keys where the ending does not say it.
UNIT_SUFFIXES = (("_m_s2", "m/s²"), ("_m_s", "m/s"), ("_us", "µs"), ("_s", "s"), ("_m", "m"),
                 ("_fraction", "share"), ("_steps", "samples"), ("_ticks", "ticks"))  # fmt: skip
UNITS = {
    "max_input_violation": "m/s²", "eso_error_rms": "m/s²", "eso_error_bound": "m/s²",
    "eso_error_max_after_settle": "m/s²", "disturbance_bound": "m/s²",
    "disturbance_bound_used": "m/s²", "disturbance_rate_bound": "m/s³",
    "leader_accel_max": "m/s²", "r_bar": "m/s²", "qp_max_slack": "m/s²",
    "realtime_factor": "× real time", "fto_settle_tolerance": "m/s",
    "qp_modified_fraction_per_follower": "share", "steps": "plant steps",
    "min_safety_margin_pair": "followers",
}  # fmt: skip


def group_of(key: str) -> str:
    for name, prefixes in GROUPS:
        if any(key == p or key.startswith(p) for p in prefixes):
            return name
    return "run"


def unit_of(key: str) -> str:
    if key in UNITS:
        return UNITS[key]
    return next((unit for suffix, unit in UNIT_SUFFIXES if key.endswith(suffix)), "")


def _cell(value) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, list):
        text = ", ".join(_cell(v) for v in value[:8])
        return f"[{text}{', …' if len(value) > 8 else ''}]"
    return "—" if value is None else str(value)


def metrics_tables(results: Sequence, labels: Sequence[str]) -> str:
    """One table per group (in GROUPS' order, then "run"), rows in metrics.json's order."""
    keys: list[str] = []
    for r in results:
        keys += [k for k in r.metrics if k not in keys and k not in NOT_TABULATED]
    order = [name for name, _ in GROUPS] + ["run"]
    head = "".join(f"<th>{html.escape(label)}</th>" for label in labels)
    out = []
    for group in order:
        rows = "".join(
            f"<tr><td>{html.escape(k)}</td><td>{html.escape(unit_of(k))}</td>"
            + "".join(f"<td>{html.escape(_cell(r.metrics.get(k)))}</td>" for r in results)
            + "</tr>"
            for k in keys if group_of(k) == group
        )  # fmt: skip
        if rows:
            out.append(f'<div><h3>{group}</h3><table data-group="{group}"><tr><th>metric</th>'
                       f"<th>unit</th>{head}</tr>{rows}</table></div>")  # fmt: skip
    return "".join(out)
