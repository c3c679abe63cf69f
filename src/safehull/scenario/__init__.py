"""A validated scenario: a TOML file in, a frozen :class:`Scenario` out, every value the
simulator, the station, the metrics and the views consume derived once.

The rooms, in the order :func:`build_scenario` uses them: :mod:`.checks` (budgets, safe
start, vehicle, FTO step), :mod:`.team`, :mod:`.observers`, :mod:`.safety`,
:mod:`.disturbance`; :mod:`.model` is the Scenario itself, :mod:`.design` the controller
design derived from it. The file format is :mod:`safehull.config`.
"""

from safehull.config.errors import ScenarioError
from safehull.config.load import shipped_scenarios
from safehull.scenario.build import build_scenario, load_scenario, parse_scenario, scenario_schema
from safehull.scenario.model import Scenario

__all__ = [
    "Scenario",
    "ScenarioError",
    "build_scenario",
    "load_scenario",
    "parse_scenario",
    "scenario_schema",
    "shipped_scenarios",
]
