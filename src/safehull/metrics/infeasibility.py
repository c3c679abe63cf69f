"""What the event table of infeasible periods (safehull.sim.infeasibility) says about a run:
how many periods, and each recorded one explained in names a reader knows."""

from __future__ import annotations

import numpy as np

from safehull.sim import counters
from safehull.sim.counters import (
    EV_BOX,
    EV_END,
    EV_FOLLOWER,
    EV_MAX_SLACK,
    EV_ROWS,
    EV_SIZE,
    EV_START,
    EV_STATIC_KEPT,
    EV_TICKS,
)

#: The box faces in the order of the event's bit mask.
BOX_FACE_NAMES = ("+x", "-x", "+y", "-y", "+z", "-z")
#: Events listed in metrics.json (all of them stay counted).
LISTED_EVENTS = 200


def describe_event(ev: np.ndarray, n_walls: int, control_dt: float) -> dict:
    """One event row as a dict (followers, walls and obstacles 1-based)."""
    conflict: dict[str, list] = {"followers": [], "walls": [], "obstacles": [], "box": []}
    size = int(ev[EV_SIZE])
    for r in range(max(size, 0)):
        code = int(ev[EV_ROWS + r])
        if code >= 0:
            conflict["followers"].append(code + 1)
        elif -1 - code < n_walls:
            conflict["walls"].append(-code)
        else:
            conflict["obstacles"].append(-1 - code - n_walls + 1)
    box = int(ev[EV_BOX])
    conflict["box"] = [name for f, name in enumerate(BOX_FACE_NAMES) if box >> f & 1]
    return {
        "follower": int(ev[EV_FOLLOWER]) + 1,
        "start_s": float(ev[EV_START]),
        "end_s": float(ev[EV_END] + control_dt),
        "ticks": int(ev[EV_TICKS]),
        "max_slack_m_s2": float(ev[EV_MAX_SLACK]),
        "walls_obstacles_kept": bool(ev[EV_STATIC_KEPT]),
        "explained": size >= 0,
        "conflict": conflict,
    }


def infeasibility_metrics(recorder, n_walls: int, control_dt: float) -> dict:
    """``infeasible_periods`` (every period begun), ``infeasible_events`` (the first
    LISTED_EVENTS, by start), ``infeasible_events_unlisted`` (the rest, recorded or not)."""
    c = recorder.counters
    periods = int(c[counters.C_INFEASIBLE_PERIODS])
    rows = int(recorder.events_recorded[0])
    listed = [describe_event(recorder.events[e], n_walls, control_dt)
              for e in range(min(rows, LISTED_EVENTS))]  # fmt: skip
    return {
        "infeasible_periods": periods,
        "infeasible_events": listed,
        "infeasible_events_unlisted": periods - len(listed),
    }


def conflict_text(event: dict) -> str:
    """What conflicted: 'followers 5, 9; obstacle 2; box +x'."""
    if not event["explained"]:
        return "no conflict found by the fast path"
    c = event["conflict"]
    parts = [f"{key if len(c[key]) > 1 else key[:-1]} {', '.join(map(str, c[key]))}"
             for key in ("followers", "walls", "obstacles") if c[key]]  # fmt: skip
    if c["box"]:
        parts.append("box " + ", ".join(c["box"]))
    return "; ".join(parts)


def describe_conflict(event: dict) -> str:
    """'follower 4 at 12.40-12.60 s: followers 5, 9; obstacle 2; box +x' for the summary."""
    return (f"follower {event['follower']} at {event['start_s']:.2f}-{event['end_s']:.2f} s: "
            f"{conflict_text(event)}")  # fmt: skip
