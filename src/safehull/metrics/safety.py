"""Which safety guarantee a run lost, and when: a run in which any pair, wall or obstacle
margin went below zero is ``unsafe``, never ``ok`` (docs/design.md, erratum 18).

The losses are read from a run's metrics (the recorder checks every plant step): the
first step any pair (wall, obstacle) margin was below zero, and the deepest violation with
who. They are listed in the order they began.
"""

from __future__ import annotations

#: What a run's status becomes when it lost a margin (and ended otherwise normally).
UNSAFE = "unsafe"


def safety_losses(metrics: dict) -> list[dict]:
    """The margins a run lost: one entry per kind (pair, wall, obstacle) whose smallest
    margin is below zero, earliest first.

    Each entry: ``kind``, ``min_margin_m`` (the deepest violation), ``at_s`` (when it began;
    for a record without that, such as a flight's, when it was deepest), ``who`` (the
    followers of the closest pair, or the follower and the wall / obstacle of the deepest
    violation, 1-based), and for pairs ``collision_steps``.
    """
    out = []
    pair = metrics.get("min_safety_margin_m")
    if pair is not None and pair < 0.0:
        first = metrics.get("first_collision_time_s")
        out.append({
            "kind": "pair",
            "min_margin_m": pair,
            "at_s": first if first is not None else metrics.get("min_safety_margin_time_s"),
            "who": list(metrics.get("min_safety_margin_pair") or []),
            "collision_steps": int(metrics.get("collision_steps", 0)),
        })  # fmt: skip
    for kind in ("wall", "obstacle"):
        value = metrics.get(f"min_{kind}_margin_m")
        if value is not None and value < 0.0:
            follower = metrics.get(f"min_{kind}_margin_follower")
            which = metrics.get(f"min_{kind}_margin_{kind}")
            first = metrics.get(f"first_{kind}_breach_time_s")
            out.append({
                "kind": kind,
                "min_margin_m": value,
                "at_s": first if first is not None else metrics.get(f"min_{kind}_margin_time_s"),
                "who": [w for w in (follower, which) if w is not None],
            })  # fmt: skip
    return sorted(out, key=lambda e: float("inf") if e["at_s"] is None else e["at_s"])


def describe_loss(loss: dict) -> str:
    """One line for the summary: what was lost, when it began, who went deepest, how deep."""
    who, kind = loss["who"], loss["kind"]
    if kind == "pair":
        whom = f"pair {who[0]}-{who[1]}" if len(who) == 2 else "a pair"
    else:
        whom = f"follower {who[0]} and {kind} {who[1]}" if len(who) == 2 else f"a {kind}"
    at = f"first at t = {loss['at_s']:.2f} s; " if loss["at_s"] is not None else ""
    return f"{kind} margin lost: {at}deepest {whom} (min {loss['min_margin_m']:.3g} m)"


def apply_safety_status(metrics: dict, allowed: bool) -> None:
    """Record the losses in ``metrics`` (``safety_lost``, ``unsafe_allowed``); a run that
    ended normally but lost a margin gets status ``unsafe``."""
    losses = safety_losses(metrics)
    metrics["safety_lost"] = losses
    metrics["unsafe_allowed"] = bool(allowed)
    if losses and metrics.get("status") == "ok":
        metrics["status"] = UNSAFE
