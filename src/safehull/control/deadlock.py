"""Deadlock: seen from the follower's own data, left by a consistent turn of its nominal
command (docs/safety-methods.md, "Deadlock").

A CBF-QP has equilibria away from the goal: the active rows cancel the nominal command
and the follower rests where it is (Grover et al., "Why does symmetry cause deadlocks?",
IFAC 2020). A symmetric swap is the typical one: two followers head-on, each row pushing
back exactly what the nominal pushes forward.

Detection reads only the follower's own tick: it is *stalled* when it is slow
(||v|| < speed), its nominal command asks for an acceleration (||p|| > push, p the
nominal's net acceleration) and the filter took at least half of it away
(q . p < p . p / 2, q the filtered one). Stalled for ``after`` seconds, it *escapes*: for
``hold`` seconds its nominal command is turned by ``turn`` about the world's z axis
(counter-clockwise seen from above; about the y axis when the push is nearly vertical)
before the QP, which still filters it: every row is kept. Every follower turns the same
way, so two followers head-on veer apart instead of into each other (traffic's
"keep right" as a rotation); it is deterministic, no random perturbation.

The follower's deadlock state is a (ESCAPE_WIDTH,) array, advanced in place:
[stalled for (s), escape time left (s), escapes (count), stalled in all (s)].
Detection runs always (the metrics count stalls under every method); the turn only when
``deadlock_resolve`` is set.
"""

from __future__ import annotations

import numba as nb
import numpy as np

STALLED_FOR, ESCAPE_LEFT, ESCAPES, STALLED_TOTAL = 0, 1, 2, 3
ESCAPE_WIDTH = 4


def make_escape(n: int) -> np.ndarray:
    """The deadlock state of n followers, (n, ESCAPE_WIDTH), nobody stalled."""
    return np.zeros((n, ESCAPE_WIDTH))


@nb.njit(cache=True, inline="always")
def turn_nominal(design, escape, y0, literal):
    """Turn the nominal command y0 (the QP's target, in place) while escaping.

    What is turned is its net acceleration p: y0 itself in the acceleration form,
    y0 + g_bar in the literal form (``literal``). Returns whether it was turned.
    """
    d = design
    if not d.deadlock_resolve or escape[ESCAPE_LEFT] <= 0.0:
        return False
    o0, o1, o2 = (-d.gravity[0], -d.gravity[1], -d.gravity[2]) if literal else (0.0, 0.0, 0.0)
    p0, p1, p2 = y0[0] - o0, y0[1] - o1, y0[2] - o2
    c, s = np.cos(d.deadlock_turn), np.sin(d.deadlock_turn)
    horizontal = np.sqrt(p0 * p0 + p1 * p1)
    if horizontal >= 0.1 * np.sqrt(p0 * p0 + p1 * p1 + p2 * p2):
        y0[0] = c * p0 - s * p1 + o0
        y0[1] = s * p0 + c * p1 + o1
    else:  # a vertical push (followers stacked): tilt it about the world's y axis
        y0[0] = c * p0 + s * p2 + o0
        y0[2] = -s * p0 + c * p2 + o2
    return True


@nb.njit(cache=True, inline="always")
def watch_stall(design, escape, v, y0, y, literal, dt):
    """Advance the deadlock state over a tick of length dt from the follower's speed v,
    its nominal command y0 and the filtered command y (both on the QP's variable, as in
    :func:`turn_nominal`). Returns whether an escape starts now."""
    d = design
    if escape[ESCAPE_LEFT] > 0.0:
        escape[ESCAPE_LEFT] = max(0.0, escape[ESCAPE_LEFT] - dt)
        return False
    pp = 0.0
    qp = 0.0
    vv = 0.0
    for k in range(3):
        offset = -d.gravity[k] if literal else 0.0
        p = y0[k] - offset
        pp += p * p
        qp += (y[k] - offset) * p
        vv += v[k] * v[k]
    stalled = (vv < d.deadlock_speed * d.deadlock_speed
               and pp > d.deadlock_push * d.deadlock_push and qp < 0.5 * pp)  # fmt: skip
    if not stalled:
        escape[STALLED_FOR] = 0.0
        return False
    escape[STALLED_FOR] += dt
    escape[STALLED_TOTAL] += dt
    if escape[STALLED_FOR] >= d.deadlock_after and escape[STALLED_FOR] - dt < d.deadlock_after:
        escape[ESCAPES] += 1.0  # once per stall: an unresolved one keeps counting its time
        if d.deadlock_resolve:
            escape[STALLED_FOR] = 0.0
            escape[ESCAPE_LEFT] = d.deadlock_hold
            return True
    return False
