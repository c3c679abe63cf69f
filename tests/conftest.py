"""Shared fixtures: the paper runs are simulated once per session (about 0.2 s each after
the first compilation, which numba caches on disk).

With pytest-xdist (the default, ``-n auto``) the controller first compiles the
simulator's loops into that cache, the groups of tests/warm_cache.py side by side, so
that the workers load them instead of each compiling its own."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import safehull

WARM_CACHE = Path(__file__).with_name("warm_cache.py")


def pytest_configure(config):
    if hasattr(config, "workerinput") or config.option.collectonly:
        return  # a worker (the controller warmed the cache) or nothing will run
    workers = getattr(config.option, "numprocesses", None)
    if not workers:
        return  # one process: it compiles as it goes
    from warm_cache import GROUPS

    began = time.perf_counter()
    procs = {
        group: subprocess.Popen(
            [sys.executable, str(WARM_CACHE), group],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )  # fmt: skip
        for group in GROUPS
    }
    lines = []
    for group, proc in procs.items():
        out, _ = proc.communicate()
        status = "" if proc.returncode == 0 else f" (failed, exit {proc.returncode})"
        lines.append(f"  {group}{status}: " + "; ".join(out.strip().splitlines()[-4:]))
    reporter = config.pluginmanager.get_plugin("terminalreporter")
    if reporter is not None:
        reporter.write_line(
            f"compiled the simulator's loops once for the workers in "
            f"{time.perf_counter() - began:.0f} s:"
        )
        for line in lines:
            reporter.write_line(line)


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
