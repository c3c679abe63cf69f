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

from safehull._version import __version__  # noqa: E402
from safehull.config.errors import ScenarioError  # noqa: E402
from safehull.output import save_run  # noqa: E402
from safehull.results.result import Result, load_result  # noqa: E402
from safehull.run import simulate  # noqa: E402
from safehull.scenario.build import load_scenario  # noqa: E402
from safehull.scenario.model import Scenario  # noqa: E402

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
