"""Shared fixtures: the paper runs are simulated once per session (about 0.2 s each after
the first compilation, which numba caches on disk for every worker).

The tests run on every core (pytest-xdist, ``-n auto --dist loadgroup``). The loopback
flights (marker ``flight``) run one after the other on one worker, first: they keep time
against the wall clock (two at once would share the cores with each other's simulated
vehicles) and they are the longest unit, so the other worker runs the rest meanwhile.
Tests that compile the same loop (the RotorPy plant's) are grouped too: two workers
compiling it at the same moment would each pay for it (numba's cache is shared, but only
once written)."""

from __future__ import annotations

import numpy as np
import pytest

import safehull

#: xdist groups in the order they are handed out: the longest first, and last the flight
#: judged by its timing under load, when the other worker is past the compilations.
GROUPS = ("flights", "rotorpy", None, "timed")


def _group(item) -> str | None:
    if item.originalname in TIMED_FLIGHTS:
        return "timed"
    if item.get_closest_marker("flight") is not None:
        return "flights"
    if item.path.name == "test_rotorpy.py":
        return "rotorpy"
    return None


#: Flights that also simulate (a reference run, the mocap demo's): last among the flights,
#: so that the simulator's loop is compiled (and cached) by the other worker meanwhile, not
#: by both at once (measured: ~2 min of CPU twice on a 2-core box).
SIMULATING_FLIGHTS = (
    "test_the_demo_replays_a_simulated_run_to_every_vehicle",
    "test_experiment_flown_end_to_end_with_a_link_cut",
    "test_per_vehicle_processes_fly_the_experiment_with_a_link_cut",
    "test_the_whole_experiment_flown_by_the_ground_station",
)


def pytest_collection_modifyitems(config, items):
    for item in items:
        group = _group(item)
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))
    items.sort(key=lambda item: (GROUPS.index(_group(item)),
                                 item.originalname in SIMULATING_FLIGHTS))  # fmt: skip


#: Flights judged by their timing under load (p99 jitter with ten vehicle processes).
TIMED_FLIGHTS = ("test_ten_vehicles_on_loopback",)


@pytest.fixture(scope="session")
def paper_runs():
    """Results of the three shipped paper scenarios, by name."""
    return {
        name: safehull.simulate(safehull.load_scenario(name))
        for name in ("paper-nominal", "paper-ecbf", "paper-ecbf-smooth")
    }


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
