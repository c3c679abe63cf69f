"""What a follower hears each tick (Algorithm 3.5): the only team information its law reads.

- from its graph neighbours (followers j with a_ij > 0): x_j, v_j, v_hat_jd, with a_ij;
- from the leaders it listens to: p_j, q_j, with a_ij;
- from the followers it senses (candidates for a safety row): x_j, v_j, with their drag
  rho_j and input bound alpha_j (design constants a vehicle announces once; the pair
  constraint (56)-(60) needs them), and each message's age (control.staleness).

A :class:`Heard` is a set of preallocated buffers; ``counts`` says how many rows of each
kind are valid this tick. Whoever delivers messages (the simulator's team tick, a ground
station, a follower's own radio) fills it; the law never sees who else exists.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

#: Entries of :attr:`Heard.counts`.
NEIGHBOURS = 0
LEADERS = 1
SENSED = 2


class Heard(NamedTuple):
    """One follower's inbox for a tick (units SI; K, L, S the buffer capacities)."""

    counts: np.ndarray  # (3,) int64: valid rows of neighbours, leaders, sensed
    neighbour_x: np.ndarray  # (K, 3) m
    neighbour_v: np.ndarray  # (K, 3) m/s
    neighbour_vhat: np.ndarray  # (K, 3) their FTO estimates v_hat_jd, m/s
    neighbour_weight: np.ndarray  # (K,) a_ij
    leader_p: np.ndarray  # (L, 3) m
    leader_q: np.ndarray  # (L, 3) m/s
    leader_weight: np.ndarray  # (L,) a_ij
    sensed_x: np.ndarray  # (S, 3) m
    sensed_v: np.ndarray  # (S, 3) m/s
    sensed_drag: np.ndarray  # (S, 3) rho_j
    sensed_alpha: np.ndarray  # (S,) alpha_j, m/s^2
    sensed_age: np.ndarray  # (S,) how old each sensed message is, s (0: sent this tick)


def make_heard(max_neighbours: int, max_leaders: int, max_sensed: int) -> Heard:
    """Empty buffers for at most the given numbers of messages of each kind."""
    k, m, s = max(1, max_neighbours), max(1, max_leaders), max(1, max_sensed)
    return Heard(
        counts=np.zeros(3, dtype=np.int64),
        neighbour_x=np.zeros((k, 3)),
        neighbour_v=np.zeros((k, 3)),
        neighbour_vhat=np.zeros((k, 3)),
        neighbour_weight=np.zeros(k),
        leader_p=np.zeros((m, 3)),
        leader_q=np.zeros((m, 3)),
        leader_weight=np.zeros(m),
        sensed_x=np.zeros((s, 3)),
        sensed_v=np.zeros((s, 3)),
        sensed_drag=np.zeros((s, 3)),
        sensed_alpha=np.zeros(s),
        sensed_age=np.zeros(s),
    )
