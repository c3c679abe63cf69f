"""safehull: safety-critical containment control for quadrotor teams.

The paper's controller (ESO, fixed-time observer, backstepping nominal law, ECBF-QP
safety filter) on a compiled simulator. Start with::

    import safehull
    scenario = safehull.load_scenario("paper-ecbf")
    result = safehull.simulate(scenario)
    safehull.save_run(result, "runs/paper-ecbf")
"""

from ._numba_cache import configure as _configure_numba_cache

_configure_numba_cache()

from .output import save_run  # noqa: E402
from .results import Result, load_result, simulate  # noqa: E402
from .scenario import Scenario, ScenarioError, load_scenario  # noqa: E402

__version__ = "0.2.0"
__all__ = [
    "Result",
    "Scenario",
    "ScenarioError",
    "load_result",
    "load_scenario",
    "save_run",
    "simulate",
]
