"""Shared fixtures: the paper runs are simulated once per session (about 0.2 s each after
the first compilation, which numba caches on disk)."""

from __future__ import annotations

import numpy as np
import pytest

import safehull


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
