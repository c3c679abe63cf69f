"""Shared fixtures: the paper runs are simulated once per session (about 0.2 s each after
the first compilation, which numba caches on disk for every worker).

The tests run on every core (pytest-xdist, ``-n auto --dist loadgroup``). The loopback
flights (marker ``flight``) run one after the other on one worker: they keep time against
the wall clock, and two at once would share the cores with each other's simulated
vehicles; the other worker meanwhile runs the rest."""

from __future__ import annotations

import numpy as np
import pytest

import safehull


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.get_closest_marker("flight") is not None:
            item.add_marker(pytest.mark.xdist_group("flights"))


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
