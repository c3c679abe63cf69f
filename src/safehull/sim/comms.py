"""The simulator's communication and measurement model.

What a follower hears from another follower is a message that follower broadcast at one
of its control samples, delivered after a delay, possibly lost, and held until a newer
one arrives (the ground station's peer link does the same: the newest by sequence is
held). What it measures of itself is the true state plus noise, and that measurement is
also what it broadcasts. The leaders' messages are ideal (the virtual leaders are
computed where they are needed).

Per message (sender j, its control sample k', receiver i):

- delay  ``max(0, delay_s + U(-jitter_s, jitter_s))``: usable from the first control
  sample at or after ``t_k' + delay`` (a message arriving between samples waits);
- lost with probability ``loss``, independently per receiving link;
- receiver i uses, at sample k, the newest message of j that has arrived and was not
  lost; at the start every follower knows the others' start states (sample 0).

Noise: every follower measures ``x + N(0, position_noise_m^2)`` and
``v + N(0, velocity_noise_m_s^2)`` per axis each control sample.

The draws are counter-based (a hash of seed, kind, sample, sender and receiver; no
generator state): the compiled loop allocates nothing, the run does not depend on how it
is cut into chunks, and the same message is lost or kept whether a follower reads it for
its consensus terms or for a safety row. The loop keeps the broadcast samples of the last
``hold_s`` (plus the largest delay): a link with nothing newer in that window is counted
(``stale_link_reads``) and read from the window's oldest sample.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba as nb
import numpy as np

from safehull.links import LinkSettings, history_window
from safehull.sim.counters import C_MESSAGE_AGE_MAX, C_STALE_LINK_READS

#: Draw kinds, mixed into the hash so that the streams are independent.
_LOSS, _DELAY, _NOISE = 1, 2, 3


class Comms(NamedTuple):
    """The communication model's constants and the loop's history of broadcasts."""

    active: bool  # any delay, loss or noise (else the bus is delivered as it is)
    delay: float  # s
    jitter: float  # s
    loss: float  # probability in [0, 1)
    position_noise: float  # m (standard deviation per axis)
    velocity_noise: float  # m/s
    seed: np.uint64
    control_dt: float  # s
    history: np.ndarray  # (W, N, 9) broadcast x, v, v_hat of the last W control samples
    inbox_x: np.ndarray  # (N, 3) scratch: the rows one follower reads this tick
    inbox_v: np.ndarray
    inbox_vhat: np.ndarray
    inbox_age: np.ndarray  # (N,) scratch: how old each row's message is, s


def make_comms(links: LinkSettings, n: int, control_dt: float, seed: int) -> Comms:
    """The model for a scenario's links (:class:`~safehull.links.LinkSettings`) and N
    followers."""
    active = links.active
    window = history_window(links.delay, links.jitter, links.hold, control_dt) if active else 1
    rows = n if active else 1
    return Comms(
        active, float(links.delay), float(links.jitter), float(links.loss),
        float(links.position_noise), float(links.velocity_noise), np.uint64(seed),
        float(control_dt), np.zeros((window, rows, 9)), np.zeros((rows, 3)),
        np.zeros((rows, 3)), np.zeros((rows, 3)), np.zeros(rows),
    )  # fmt: skip


# --- Counter-based draws. --------------------------------------------------------------


@nb.njit(cache=True, inline="always")
def _mix(z):
    """splitmix64's finaliser: a bijection of uint64 with good avalanche."""
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@nb.njit(cache=True, inline="always")
def uniform(seed, kind, sample, a, b):
    """A uniform draw in [0, 1) for (seed, kind, sample, a, b): the same inputs, the
    same number."""
    z = _mix(seed + np.uint64(0x9E3779B97F4A7C15) * np.uint64(kind))
    z = _mix(z ^ np.uint64(sample))
    z = _mix(z ^ (np.uint64(a) << np.uint64(32)) ^ np.uint64(b))
    return float(z >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@nb.njit(cache=True, inline="always")
def normal(seed, kind, sample, a, b):
    """A standard normal draw (Box-Muller on two counter-based uniforms)."""
    u1 = 1.0 - uniform(seed, kind, sample, a, 2 * b)  # (0, 1]
    u2 = uniform(seed, kind, sample, a, 2 * b + 1)
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


# --- Delivery. ---------------------------------------------------------------------------


@nb.njit(cache=True, inline="always")
def measure(comms, k, x, v, vhat, bus_x, bus_v, bus_vhat):
    """Control sample k's broadcast: the measured x, v (true state plus noise) and the
    estimates, into the bus and the history."""
    measure_rows(comms, k, x, v, vhat, bus_x, bus_v, bus_vhat, 0, x.shape[0])


@nb.njit(cache=True, inline="always")
def measure_rows(comms, k, x, v, vhat, bus_x, bus_v, bus_vhat, first, last):
    """:func:`measure` for followers first <= i < last (a thread's block, sim.crew: each
    follower's noise is drawn from its own counter, so the blocks are independent)."""
    noisy = comms.position_noise > 0.0 or comms.velocity_noise > 0.0
    for i in range(first, last):
        for d in range(3):
            bus_x[i, d] = x[i, d]
            bus_v[i, d] = v[i, d]
            bus_vhat[i, d] = vhat[i, d]
            if noisy:
                bus_x[i, d] += comms.position_noise * normal(comms.seed, _NOISE, k, i, d)
                bus_v[i, d] += comms.velocity_noise * normal(comms.seed, _NOISE, k, i, 3 + d)
    if comms.active:
        slot = comms.history[k % comms.history.shape[0]]
        for i in range(first, last):
            for d in range(3):
                slot[i, d] = bus_x[i, d]
                slot[i, 3 + d] = bus_v[i, d]
                slot[i, 6 + d] = bus_vhat[i, d]


@nb.njit(cache=True, inline="always")
def arrived(comms, sender, receiver, sent, now):
    """Whether the message ``sender`` broadcast at sample ``sent`` has reached ``receiver``
    by sample ``now`` (delayed, and not lost)."""
    if comms.loss > 0.0 and uniform(comms.seed, _LOSS, sent, sender, receiver) < comms.loss:
        return False
    delay = comms.delay
    if comms.jitter > 0.0:
        delay += comms.jitter * (2.0 * uniform(comms.seed, _DELAY, sent, sender, receiver) - 1.0)
    return (now - sent) * comms.control_dt >= delay - 1e-9 * comms.control_dt


@nb.njit(cache=True, inline="always")
def newest_message(comms, now, sender, receiver, counters):
    """The sample of the newest message of ``sender`` that ``receiver`` holds at sample
    ``now`` (0 at the start: the start states are known); counts stale reads and the
    largest age."""
    window = comms.history.shape[0]
    oldest = max(0, now - window + 1)
    found = oldest
    stale = True
    for sent in range(now, oldest - 1, -1):
        if sent == 0 or arrived(comms, sender, receiver, sent, now):
            found, stale = sent, False
            break
    if stale:
        counters[C_STALE_LINK_READS] += 1
    age = (now - found) * comms.control_dt
    if age > counters[C_MESSAGE_AGE_MAX]:
        counters[C_MESSAGE_AGE_MAX] = age
    return found


@nb.njit(cache=True, inline="always")
def _deliver_row(comms, now, sender, receiver, counters):
    sent = newest_message(comms, now, sender, receiver, counters)
    slot = comms.history[sent % comms.history.shape[0]]
    comms.inbox_age[sender] = (now - sent) * comms.control_dt
    for d in range(3):
        comms.inbox_x[sender, d] = slot[sender, d]
        comms.inbox_v[sender, d] = slot[sender, 3 + d]
        comms.inbox_vhat[sender, d] = slot[sender, 6 + d]


@nb.njit(cache=True, inline="always")
def deliver(comms, now, i, team, sensed_ptr, sensed_index, bus_x, bus_v, bus_vhat, counters):
    """Fill the rows of the inbox bus that follower i reads at sample ``now`` (its graph
    neighbours, the followers it senses, itself): what it holds of each, and its own
    measurement now. Rows it does not read are left as they are."""
    for e in range(team.neighbour_ptr[i], team.neighbour_ptr[i + 1]):
        _deliver_row(comms, now, team.neighbour_index[e], i, counters)
    for e in range(sensed_ptr[i], sensed_ptr[i + 1]):
        _deliver_row(comms, now, sensed_index[e], i, counters)
    comms.inbox_age[i] = 0.0
    for d in range(3):
        comms.inbox_x[i, d] = bus_x[i, d]
        comms.inbox_v[i, d] = bus_v[i, d]
        comms.inbox_vhat[i, d] = bus_vhat[i, d]
