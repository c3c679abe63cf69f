"""The centralized safety filter (``safety.method = "centralized"``), (C1)-(C3) of
docs/safety-methods.md: one QP for the whole team per control period, every pair's
constraint (59) once and whole, no split (60).

The paper splits each pair's constraint A_ij (y_i - y_j) <= b_bar_ij - A_ij (Delta_hat_i -
Delta_hat_j) between the two followers in proportion to their input bounds (60), so that
each can solve its own small QP. A computer that holds every follower's state can keep the
pair constraint itself (the Robotarium's barrier certificates, Wang, Ames & Egerstedt
2017):

    min_y  sum_i ||y_i - y0_i||^2                                                  (C1)
    s.t.   A_ij (y_i - y_j) <= b_bar_ij - A_ij (Delta_hat_i - Delta_hat_j)   each sensed pair
           the follower's own wall and obstacle rows, -alpha_i <= y_i <= alpha_i  (C2)

with A_ij, b_bar_ij of (56)-(58) (:func:`central_pair_row`: the ECBF row with share 1 and
the two estimates' difference; each follower's disturbance term counts once: Delta_bar of
both, or the mean of their two terms). Every decentralized solution is feasible for (C1)-(C2)
(the two shares add up to the whole row), so the central optimum is never farther from the
nominal commands, and where the split leaves one follower's share infeasible the team's QP
may still be feasible. When it is not, the pair rows give up the least uniform amount s*
(an LP) with the walls, obstacles and boxes kept, as a follower's QP does (C3); only if
those cannot be kept either do they relax too.

The rows are built from the bus (:func:`safehull.control.team.team_rows`), the QP is
solved by Clarabel (:mod:`safehull.control.team_qp`); the simulator's driver is
:mod:`safehull.sim.central`. A follower's own law still runs its observers and its nominal
command; only the filter is the team's.
"""

from __future__ import annotations

import numba as nb

from safehull.control.ecbf import ecbf_row

CENTRAL = 4


@nb.njit(cache=True, inline="always")
def central_pair_row(x_i, v_i, x_j, v_j, drag_i, drag_j, metric, safe_distance, gain_h,
                     gain_hdot, term_i, term_j, hat_difference, row):  # fmt: skip
    """The whole pair constraint (C2) on (y_i - y_j), normalized, into ``row`` (unit
    normal, right-hand side): (56)-(59) with share 1, the disturbance term 2 ||A_ij|| times
    the mean of the two followers' terms (Delta_bar or zeta_1 each), and
    ``hat_difference`` = Delta_hat_i - Delta_hat_j (zeros in the worst-case mode). Returns
    ||A_ij|| (0 when the two coincide)."""
    return ecbf_row(x_i, v_i, x_j, v_j, drag_i, drag_j, metric, safe_distance, gain_h,
                    gain_hdot, 1.0, 0.5 * (term_i + term_j), hat_difference, row)  # fmt: skip
