"""The station's hold on time while a mission flies (station/timing.py): each setting in
force inside the mission, each undone after it, a refusal said, never raised."""

from __future__ import annotations

import gc
import os

import pytest

from safehull.station.timing import mission_timing
from safehull.station.vehicles import demo_vehicles, parse_vehicles


def _cfg(**settings):
    import tomli_w

    return parse_vehicles(tomli_w.dumps(settings) + demo_vehicles([14601]), 1)


def test_the_collector_is_frozen_during_the_mission_and_back_after():
    said = []
    assert gc.isenabled()
    with mission_timing(_cfg(), said.append):
        assert not gc.isenabled() and gc.get_freeze_count() > 0
    assert gc.isenabled() and gc.get_freeze_count() == 0
    with mission_timing(_cfg(gc_frozen=False), said.append):
        assert gc.isenabled()


def test_affinity_and_realtime_priority_held_then_restored_or_refused_with_a_word():
    cores = sorted(os.sched_getaffinity(0))
    policy = os.sched_getscheduler(0)
    said = []
    with mission_timing(_cfg(cpu_affinity=[cores[-1]], realtime_priority=10), said.append):
        assert os.sched_getaffinity(0) == {cores[-1]}
        if os.sched_getscheduler(0) == os.SCHED_FIFO:
            assert "real-time priority 10 (SCHED_FIFO)" in said
        else:  # not permitted here: said, and it flies at normal priority
            assert any(text.startswith("real-time priority refused") for text in said)
    assert sorted(os.sched_getaffinity(0)) == cores
    assert os.sched_getscheduler(0) == policy


def test_a_bad_setting_is_refused_by_key():
    from safehull.config.errors import ScenarioError

    with pytest.raises(ScenarioError, match="realtime_priority"):
        _cfg(realtime_priority=100)
    with pytest.raises(ScenarioError, match="cpu_affinity"):
        _cfg(cpu_affinity=[-1])
