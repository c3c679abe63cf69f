"""Compile the simulator's loops into numba's on-disk cache, one group per process:
``python tests/warm_cache.py GROUP``. tests/conftest.py runs the groups side by side before
pytest-xdist starts its workers, so that each loop is compiled once for all of them
instead of once per worker (compilation is most of the suite's time)."""

from __future__ import annotations

import sys
import time

import numpy as np

import safehull


def _run(name: str, **overrides) -> None:
    scenario = safehull.load_scenario(name, {"time.horizon_s": 0.02, **overrides})
    safehull.simulate(scenario)


def point_mass_rk4() -> None:
    _run("paper-ecbf")


def point_mass_euler() -> None:
    _run("paper-ecbf", **{"time.integrator": "euler"})


def rigid_body() -> None:
    _run("paper-ecbf-rigid")


def station() -> None:
    """The station's compiled law and setpoints (no link opened)."""
    from safehull.station.controller import StationController

    scenario = safehull.load_scenario("experiment")
    n = scenario.n_followers
    for per_vehicle in (False, True):
        controller = StationController(scenario, 100.0, [0] if per_vehicle else range(n),
                                       per_vehicle, [0.5] * n, [0.6] * n)  # fmt: skip
        x = np.asarray(scenario.initial_position, float)
        controller.tick(0.0, 0.01, x, np.zeros_like(x), dry=True)
        controller.attitude_setpoints(np.tile(np.eye(3), (n, 1, 1)))


def rotorpy_peer() -> None:
    try:
        import rotorpy  # noqa: F401
    except ImportError:  # the optional extra is not installed: nothing to compile
        return
    _run("paper-ecbf-rotorpy")


#: Groups of about equal compile time (measured on the 2-core box).
GROUPS = {
    "a": (point_mass_rk4, station, rigid_body),
    "b": (point_mass_euler, rotorpy_peer),
}


def main(group: str) -> None:
    for job in GROUPS[group]:
        began = time.perf_counter()
        job()
        print(f"{job.__name__}: {time.perf_counter() - began:.1f} s", flush=True)


if __name__ == "__main__":
    main(sys.argv[1])
