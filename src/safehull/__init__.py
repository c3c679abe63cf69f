"""safehull: safety-critical containment control for quadrotor teams.

The paper's controller (ESO, fixed-time observer, backstepping nominal law, ECBF-QP
safety filter) on a compiled simulator. Start with::

    import safehull
    scenario = safehull.load_scenario("paper-ecbf")
    result = safehull.simulate(scenario)
    safehull.save_run(result, "runs/paper-ecbf")
"""

from safehull._numba_cache import configure as _configure_numba_cache

_configure_numba_cache()

from safehull._numba_inlining import install as _install_inliner  # noqa: E402

_install_inliner()

from typing import TYPE_CHECKING  # noqa: E402

from safehull._version import __version__  # noqa: E402

#: The public names and the module each lives in, imported on first use (PEP 562): a
#: process that imports one room (a simulated vehicle: ``safehull.station.vehicle_sim``)
#: runs this face first, and importing every room here cost it ~1.7 s of its ~1.8 s start.
_PUBLIC = {
    "ScenarioError": "safehull.config.errors",
    "save_run": "safehull.output",
    "Result": "safehull.results.result",
    "load_result": "safehull.results.result",
    "simulate": "safehull.run",
    "load_scenario": "safehull.scenario.build",
    "Scenario": "safehull.scenario.model",
}

if TYPE_CHECKING:  # what a type checker and an editor see
    from safehull.config.errors import ScenarioError
    from safehull.output import save_run
    from safehull.results.result import Result, load_result
    from safehull.run import simulate
    from safehull.scenario.build import load_scenario
    from safehull.scenario.model import Scenario

__all__ = [
    "Result",
    "Scenario",
    "ScenarioError",
    "__version__",
    "load_result",
    "load_scenario",
    "save_run",
    "simulate",
]


def __getattr__(name: str):
    import importlib

    if name in _PUBLIC:
        value = getattr(importlib.import_module(_PUBLIC[name]), name)
    else:  # a room, as `import safehull` used to leave them all at hand: safehull.views
        try:
            value = importlib.import_module(f"{__name__}.{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"{__name__}.{name}":
                raise
            raise AttributeError(f"module 'safehull' has no attribute {name!r}") from None
    globals()[name] = value  # found directly from now on
    return value


def __dir__():
    return sorted(set(globals()) | set(_PUBLIC))
