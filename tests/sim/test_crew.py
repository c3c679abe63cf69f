"""One run on several threads (sim.crew): bit for bit the one-thread run.

- (The barrier itself: tests/sim/test_barrier.py.)
- Whole runs on 2 and 3 threads (3 > the cores of a 2-core machine: the barrier yields)
  against one thread, every log array and every piece of the final state equal: links
  that lose and delay messages (the link counters merged from each thread's), QPs that go
  infeasible (the event table kept in follower order), walls and pillars, the rigid-body
  plant, a sensing radius (the grid), a streamed run.
"""

from __future__ import annotations

import numpy as np
import pytest

import safehull
from safehull.sim.crew import serve
from safehull.sim.drive import run_engine


def _same_run(a, b):
    for field in a.log._fields:
        np.testing.assert_array_equal(getattr(a.log, field), getattr(b.log, field),
                                      err_msg=field)  # fmt: skip
    for part in a.state._fields:
        for field, value in getattr(a.state, part)._asdict().items():
            other = getattr(getattr(b.state, part), field)
            if isinstance(value, np.ndarray):
                np.testing.assert_array_equal(value, other, err_msg=f"{part}.{field}")
    assert (a.code, a.steps_done, a.samples) == (b.code, b.steps_done, b.samples)


CASES = {
    # messages lost and delayed: each thread's link counters merged; point masses in the
    # open: the pair metrics and the plant on the threads too
    "swap-6-lossy": {"time.horizon_s": 6.0},
    # a hundred in a sensing radius (the grid), its pillars taken away: the plant on the
    # threads
    "swarm-100": {"time.horizon_s": 2.0, "safety.obstacles": []},
    # a crowd through pillars: braking rows, a sensing radius (the grid)
    "crowd-pillars": {"time.horizon_s": 6.0},
    # walls, and QPs that go infeasible: the event table kept in follower order
    "corridor-walls": {},
    # the rigid-body plant with its attitude map, under the paper's disturbance
    "paper-ecbf-rigid": {"time.horizon_s": 3.0},
    # noisy measurements: each block puts its own noisy rows on the bus
    "paper-ecbf": {
        "time.horizon_s": 3.0,
        "comms.position_noise_m": 0.01,
        "comms.velocity_noise_m_s": 0.02,
    },  # fmt: skip
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_a_run_on_several_threads_is_the_one_thread_run(name):
    scenario = safehull.load_scenario(name, CASES[name])
    alone = run_engine(scenario)
    for threads in (2, 3):
        _same_run(alone, run_engine(scenario, threads=threads))
    # one compilation serves every number of threads (the crew's types do not hold it)
    assert len(serve.signatures) == 1, serve.signatures


def test_the_plant_steps_on_the_threads_where_nothing_but_point_masses_move():
    from safehull.sim.assemble import setup
    from safehull.sim.counters import N_COUNTERS
    from safehull.sim.crew import make_crew

    def steps_plant(name):
        clock, plant, world, team, state, log = setup(safehull.load_scenario(name, CASES[name]))
        return make_crew(plant, world, team, N_COUNTERS, 2).steps_plant

    assert steps_plant("swap-6-lossy") and steps_plant("swarm-100")
    # walls, pillars or a rigid body: the calling thread steps the plant
    assert not any(map(steps_plant, ["corridor-walls", "crowd-pillars", "paper-ecbf-rigid"]))


def test_the_cases_exercise_what_the_threads_keep_in_order():
    """The corridor's run really opens infeasible periods and the lossy links really
    delay messages: the equalities above check the table and the merged counters."""
    corridor = run_engine(safehull.load_scenario("corridor-walls", CASES["corridor-walls"]))
    assert corridor.state.recorder.events_recorded[0] > 0
    lossy = safehull.simulate(safehull.load_scenario("swap-6-lossy", CASES["swap-6-lossy"]))
    assert lossy.metrics["message_age_max_s"] > 0


def test_a_streamed_run_on_threads_is_the_one_thread_run(tmp_path):
    scenario = safehull.load_scenario("crowd-pillars", {"time.horizon_s": 2.0})
    chunks = {1: [], 2: []}
    for threads, kept in chunks.items():

        def sink(log, first, kept=kept):
            kept.append((first, log.x.copy()))

        run_engine(scenario, threads=threads, buffer_samples=7, sink=sink)
    assert len(chunks[1]) > 1
    for (first_a, x_a), (first_b, x_b) in zip(chunks[1], chunks[2], strict=True):
        assert first_a == first_b
        np.testing.assert_array_equal(x_a, x_b)


def test_more_threads_than_followers_give_each_thread_one_follower():
    scenario = safehull.load_scenario("paper-ecbf", {"time.horizon_s": 1.0})
    _same_run(run_engine(scenario), run_engine(scenario, threads=64))
