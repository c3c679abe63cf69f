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

import os

import numpy as np
import pytest

import safehull
from safehull.sim.threads import THREADS_VARIABLE

# One thread a run unless a test asks for more (or the caller sets the variable): the
# automatic choice would give a large team every core, and its spinning threads beside a
# loopback flight on the other worker would starve the flight's real-time station.
os.environ.setdefault(THREADS_VARIABLE, "1")

#: xdist groups in the order they are handed out: the longest first.
GROUPS = ("flights", "rotorpy", None)


def _group(item) -> str | None:
    if item.get_closest_marker("flight") is not None or item.path.name in AFTER_FLIGHTS:
        return "flights"
    if item.path.name == "test_rotorpy.py":
        return "rotorpy"
    return None


#: Flights that need neither the simulator's loop nor a reference run: first among the
#: flights, so that the other worker compiles the loop (~2-4 min of one core, cached for
#: all) while this one flies; every `fly` ends with a reference run of the simulator, and
#: under the compile lock (_numba_cache.first_compilation) it would wait for that.
EARLY_FLIGHTS = (
    "test_no_vehicle_heard_means_nobody_is_armed",
    "test_signed_links_refuse_a_vehicle_with_another_key",
    "test_forwarded_poses_arrive_as_recorded",
)
#: Whole modules of such flights: one simulated vehicle driven by MAVSDK.
EARLY_FLIGHT_MODULES = ("test_px4_conformance.py",)
#: Modules run on the flights' worker after the flights: a run on several threads keeps
#: every core busy (its threads work and spin at their barrier), which beside a flight would starve
#: the flight's real-time station and vehicles.
AFTER_FLIGHTS = ("test_crew.py", "test_barrier.py")


def _early(item) -> bool:
    return item.originalname in EARLY_FLIGHTS or item.path.name in EARLY_FLIGHT_MODULES


def pytest_collection_modifyitems(config, items):
    for item in items:
        group = _group(item)
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))
    items.sort(key=lambda item: (GROUPS.index(_group(item)), _rank(item)))


def _rank(item) -> int:
    """Order within the flights' worker: the early flights, the others, the timed one, then
    the modules that come after the flights (the worker is niced from the first of them)."""
    if item.path.name in AFTER_FLIGHTS:
        return 3
    return 2 if item.originalname in TIMED_FLIGHTS else (0 if _early(item) else 1)


#: Flights judged by their timing under load (p99 jitter with ten vehicle processes): last of
#: the flights, on their worker before it is niced, beside the other worker's niced work.
TIMED_FLIGHTS = ("test_ten_vehicles_on_loopback",)


#: The niceness the rest of the suite runs at (and every process it starts): a loopback
#: flight on one worker needs more than a core of the two a small machine has (its vehicles
#: are simulated in real time), and beside a compilation of equal priority on the other
#: worker its simulated vehicles went 0.2 s without a state message (lost) on a loaded
#: machine. Niced, the other work waits while a flight's processes have work; every flight
#: runs before its worker's first other test (``_rank``), so no flight runs niced.
YIELD_TO_FLIGHTS = 10


@pytest.fixture(autouse=True)
def _yield_to_flights(request):
    """Lower this worker to YIELD_TO_FLIGHTS once it runs a test that is not a flight (an
    unprivileged process cannot raise its priority again: the flights come first)."""
    if request.node.get_closest_marker("flight") is None:
        below = YIELD_TO_FLIGHTS - os.getpriority(os.PRIO_PROCESS, 0)
        if below > 0:
            os.nice(below)
    yield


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


@pytest.fixture
def cache_lookups(monkeypatch):
    """Every compiled part counts as on disk; the (module, function) pairs looked for, in
    order (what a caller checks before it would compile)."""
    looked = []

    def cached(module, function):
        looked.append((module, function))
        return True

    monkeypatch.setattr("safehull._numba_cache.has_cached_function", cached)
    return looked
