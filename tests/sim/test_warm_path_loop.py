"""The QP's warm path in the simulator's loop: the paper's case with each follower's
remembered active sets (control/qp_warm.py) equals, bit for bit, the same run with the
memory wiped before every control period (every QP solved cold), and the warm path
answers nearly every period."""

import numpy as np
import pytest

import safehull
from safehull.control.qp import OPTIMAL
from safehull.control.qp_warm import LAST, OTHER, make_active_sets
from safehull.sim.assemble import setup
from safehull.sim.loop import run_steps

LOGGED = ("x", "v", "u", "u_nominal", "delta_hat", "vhat", "pair_margin", "modified")


def _run(scenario, steps, cold):
    """The loop one step at a time (the log and state as one call would leave them: the
    loop's chunking does not change a run); ``cold``: the memory wiped every period. Also
    counts the periods whose memory shows a warm answer (its set kept or the two swapped)
    and those solved by the fast path."""
    clock, plant, world, team, state, log = setup(scenario, None)
    ctrl = state.controller
    fresh = make_active_sets(scenario.n_followers)
    warm = fast = 0
    for k in range(steps):
        period = k % clock.control_every == 0
        if period and cold:
            ctrl.active_sets[:] = fresh
        before = ctrl.active_sets.copy()
        run_steps(k, k + 1, clock, plant, world, team, state, log)
        if not period or cold:
            continue
        after = ctrl.active_sets
        for i in range(after.shape[0]):
            if ctrl.report.status[i] != OPTIMAL:
                continue
            fast += 1
            kept = np.array_equal(after[i, 1:], before[i, 1:])
            swapped = np.array_equal(after[i, LAST:OTHER], before[i, OTHER:]) and (
                np.array_equal(after[i, OTHER:], before[i, LAST:OTHER])
            )
            warm += kept or swapped
    rows = (steps - 1) // clock.log_every + 1
    return {name: getattr(log, name)[:rows].copy() for name in LOGGED}, warm, fast


@pytest.mark.parametrize("name", ["paper-ecbf", "paper-ecbf-smooth"])
def test_paper_case_identical_with_and_without_the_warm_path(name):
    scenario = safehull.load_scenario(name)
    steps = int(65.0 / scenario.dt)  # through the squeeze (t = 41-60 s), the filter busiest
    warm_log, warm, fast = _run(scenario, steps, cold=False)
    cold_log, _, _ = _run(scenario, steps, cold=True)
    for key in LOGGED:
        np.testing.assert_array_equal(warm_log[key], cold_log[key], err_msg=key)
    assert np.any(warm_log["modified"])  # the filter did act
    assert warm >= 0.9 * fast > 0
