"""The compiled loop against an independent NumPy implementation of the paper
(tests/sim/paper_reference.py: written from the equations, quadprog for the QP (62)).

The followers start 2.5 m apart for D_s = 2 m and the filter changes the nominal command
in every period of the first ~0.7 s, then in none, so both of its answers are compared; an
error in any block (the FTO's Jacobi snapshot, the nominal law's erratum 2, a row's sign or
share, the ESO's zero-order hold, the RK4 stages of the disturbance) moves the
trajectories far beyond round-off.
"""

from __future__ import annotations

import numpy as np
import pytest
from paper_reference import run_reference

import safehull
from safehull.sim.counters import C_MIN_MARGIN
from safehull.sim.drive import run_engine


@pytest.mark.parametrize("name", ["paper-ecbf", "paper-nominal"])
def test_the_loop_is_the_independent_implementation_to_round_off(name):
    scenario = safehull.load_scenario(name, {"time.horizon_s": 4.0})
    run = run_engine(scenario)
    ref = run_reference(scenario)
    x, u = np.asarray(run.log.x), np.asarray(run.log.u)
    assert x.shape == ref.x.shape
    assert np.abs(x - ref.x).max() < 1e-9  # m; measured: 3e-14 over 10 s
    assert np.abs(u - ref.u).max() < 1e-7  # m/s^2; measured: 3e-12
    margin = run.state.recorder.counters[C_MIN_MARGIN]
    assert abs(margin - ref.min_margin) < 1e-9
    np.testing.assert_array_equal(np.asarray(run.log.modified), ref.modified)
    if scenario.safety_enabled:
        assert 0.1 < ref.modified.mean() < 0.9  # the filter acts, then lets the command be
    else:
        assert not ref.modified.any()


def test_the_reference_refuses_what_it_does_not_model():
    scenario = safehull.load_scenario("paper-ecbf", {"safety.method": "braking"})
    with pytest.raises(ValueError, match="paper's cases"):
        run_reference(scenario, horizon=0.01)
