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


def _kernel_slice_ns() -> int | None:
    """This thread's slice as the kernel's own report shows it (``se.slice`` in
    /proc/thread-self/sched; None where it has none): read apart from sched_getattr."""
    try:
        text = open("/proc/thread-self/sched").read()  # noqa: SIM115 - one read
    except OSError:
        return None
    for line in text.splitlines():
        if line.startswith("se.slice"):
            return int(float(line.split(":")[1]))
    return None


def test_the_scheduler_slice_is_asked_for_then_given_back_or_refused_with_a_word():
    """At normal priority the slice is the kernel's read-back value inside the mission and
    the previous one after it; a kernel without custom slices (before Linux 6.12) or a
    platform without sched_setattr says so and the mission flies on."""
    from safehull.station.timing import scheduler_attributes

    try:
        before = scheduler_attributes().sched_runtime
    except OSError:
        before = None
    kernel_before = _kernel_slice_ns()
    said = []
    with mission_timing(_cfg(scheduler_slice_us=250), said.append):
        if "scheduler slice 250 us" in said:
            assert scheduler_attributes().sched_runtime == 250_000
            assert _kernel_slice_ns() in (None, 250_000)  # the scheduler's own view agrees
        else:
            assert any(text.startswith("scheduler slice 250 us refused (") for text in said)
    if before is not None:
        assert scheduler_attributes().sched_runtime == before
    assert _kernel_slice_ns() == kernel_before
    said.clear()
    with mission_timing(_cfg(scheduler_slice_us=250, realtime_priority=10), said.append):
        fifo = os.sched_getscheduler(0) == os.SCHED_FIFO
    # SCHED_FIFO has no slice: asked for only where the real-time priority was refused
    assert fifo == (not any(text.startswith("scheduler slice") for text in said))


def test_a_bad_setting_is_refused_by_key():
    from safehull.config.errors import ScenarioError

    with pytest.raises(ScenarioError, match="realtime_priority"):
        _cfg(realtime_priority=100)
    with pytest.raises(ScenarioError, match="cpu_affinity"):
        _cfg(cpu_affinity=[-1])
    with pytest.raises(ScenarioError, match="scheduler_slice_us"):
        _cfg(scheduler_slice_us=50)  # the kernel's range is 0.1-100 ms


def test_a_vehicle_that_left_offboard_during_the_mission_is_lost():
    """Its own failsafe (or a pilot) took it: its heartbeat, heard after the switch was
    acknowledged, names another mode. Before the mission, or a heartbeat from before the
    switch, says nothing."""
    from safehull.station import mavlink as ml
    from safehull.station.failsafes import own_vehicle_verdict
    from safehull.station.link import VehicleTrack

    cfg = _cfg()
    track = VehicleTrack()
    track.x[:] = 0.0
    track.position_at = track.heartbeat_at = 10.0
    track.offboard_at = 5.0
    track.custom_mode = ml.px4_custom_mode(ml.MAIN_MODE_OFFBOARD)
    assert own_vehicle_verdict(track, 10.05, cfg, flying=True) is None
    track.custom_mode = ml.px4_custom_mode(ml.MAIN_MODE_AUTO, ml.SUB_MODE_AUTO_LAND)
    verdict = own_vehicle_verdict(track, 10.05, cfg, flying=True)
    assert verdict is not None and "left OFFBOARD (now AUTO.LAND)" == verdict.reason
    assert own_vehicle_verdict(track, 10.05, cfg, flying=False) is None
    track.heartbeat_at = 5.2  # within 0.5 s of the ack: perhaps sent before the switch
    track.position_at = 10.0
    assert own_vehicle_verdict(track, 10.05, cfg, flying=True) is None


def test_the_shipped_vehicles_file_is_valid_and_names_every_key():
    """examples/VEHICLES-px4-sitl.toml parses for the experiment and shows every key of
    the file format (set or commented), so a new key cannot be left out of it."""
    import re
    from pathlib import Path

    from safehull.station.vehicles import VehicleLink, VehiclesConfig, load_vehicles

    path = Path(__file__).parents[2] / "examples" / "VEHICLES-px4-sitl.toml"
    cfg = load_vehicles(path, 3)
    assert [v.system_id for v in cfg.vehicle] == [1, 2, 3]
    assert [v.endpoint for v in cfg.vehicle][0] == "udpin:127.0.0.1:14540"
    named = set(re.findall(r"^#?\s*([a-z_]+) = ", path.read_text(), flags=re.M))
    keys = set(VehiclesConfig.model_fields) - {"vehicle"}
    assert keys <= named, sorted(keys - named)
    assert set(VehicleLink.model_fields) <= named, sorted(set(VehicleLink.model_fields) - named)
