"""Every infeasible period of a run is an event (sim/infeasibility.py): one per run of
infeasible ticks of a follower, as many ticks as the QP counted, the conflict named in
followers, walls, obstacles and box faces, and the summary says it."""

from __future__ import annotations

import numpy as np

import safehull
from safehull.cli.scenarios import summary_rows


def _periods(flags: np.ndarray) -> list[tuple[int, int, int]]:
    """(follower, first sample, samples) of each run of True in (T, N) flags."""
    out = []
    for i in range(flags.shape[1]):
        padded = np.r_[False, flags[:, i], False].astype(np.int8)
        starts = np.flatnonzero(np.diff(padded) == 1)
        ends = np.flatnonzero(np.diff(padded) == -1)
        out += [(i, int(a), int(b - a)) for a, b in zip(starts, ends, strict=True)]
    return sorted(out, key=lambda p: (p[1], p[0]))


def test_corridor_periods_match_the_logged_ticks_and_name_what_conflicts():
    # Logged every control tick, so the log's flags are the QP's outcome at every tick.
    scenario = safehull.load_scenario("corridor-walls", {"time.log_dt_s": 0.001})
    result = safehull.simulate(scenario)
    m = result.metrics
    flags = np.asarray(result.arrays["qp_infeasible"], bool)
    t = np.asarray(result.arrays["t"])
    expected = _periods(flags)
    assert m["qp_failed_steps"] == 0 and m["qp_infeasible_steps"] == flags.sum() > 100
    assert m["infeasible_periods"] == len(expected) > 0
    events = m["infeasible_events"]
    assert len(events) == min(len(expected), 200)
    assert m["infeasible_events_unlisted"] == len(expected) - len(events)
    got = sorted(((e["follower"] - 1, e["start_s"], e["ticks"]) for e in events),
                 key=lambda p: (p[1], p[0]))  # fmt: skip
    for (i, first, ticks), (gi, start, gticks) in zip(expected, got, strict=False):
        assert (gi, gticks) == (i, ticks)
        assert abs(start - t[first]) < 1e-9
    n = scenario.n_followers
    explained = [e for e in events if e["explained"]]
    assert len(explained) >= 0.9 * len(events)
    for e in explained:
        c = e["conflict"]
        members = len(c["followers"]) + len(c["walls"]) + len(c["obstacles"]) + len(c["box"])
        assert 1 <= members <= 4
        assert all(1 <= j <= n and j != e["follower"] for j in c["followers"])
        assert all(1 <= w <= scenario.n_walls for w in c["walls"])
        assert e["end_s"] > e["start_s"] and e["max_slack_m_s2"] > 0.0
        # A named follower is near at the period's start: its row was close to binding.
        k = int(np.searchsorted(t, e["start_s"] - 1e-9))
        x = np.asarray(result.arrays["x"][k])
        for j in c["followers"]:
            assert np.linalg.norm(x[e["follower"] - 1] - x[j - 1]) < 3 * scenario.safe_distance
    rows = dict(summary_rows(m))
    assert rows["infeasible periods"].startswith(f"{len(expected)}; first: follower ")


def test_a_feasible_run_has_no_period():
    m = safehull.simulate(safehull.load_scenario("paper-ecbf", {"time.horizon_s": 5.0})).metrics
    assert m["qp_infeasible_steps"] == 0
    assert m["infeasible_periods"] == 0 and m["infeasible_events"] == []
    assert "infeasible periods" not in dict(summary_rows(m))
