"""A validated scenario: TOML -> :class:`Scenario`, the design derived once.

Three rooms: :mod:`safehull.config.schema` knows the file format (pydantic models, one line
``key: reason`` per problem in a :class:`ScenarioError`), :mod:`safehull.config.load` reads files
(shipped names, ``base =``, ``--set`` overrides, the resolved TOML), and this module checks
what only the whole scenario can tell (budgets, graph reachability, k2 > r_bar, a safe
start, dt against the observers, walls and obstacles) and derives everything the loop
needs (:attr:`Scenario.controller`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from safehull.config.schema import (
    RotorPyConfig,
    ScenarioConfig,
)
from safehull.control.barriers import STATIC_WIDTH
from safehull.control.team import TeamDesign
from safehull.graph.containment import (
    ContainmentGraph,
)
from safehull.leaders import (
    LeaderManeuver,
)
from safehull.links import LinkSettings
from safehull.plant.disturbance import Fan, SinusoidSum
from safehull.plant.rigid_body import VehicleParams
from safehull.scenario.design import derive_team_design


@dataclass(frozen=True)
class Scenario:
    """A validated scenario with everything derived from it.

    Attributes
    ----------
    config : ScenarioConfig
    text : str, the resolved scenario as TOML (bases merged, overrides applied, defaults
        written out): stored with results, and re-running it reproduces the run
    graph : ContainmentGraph
    maneuver : LeaderManeuver
    disturbance : SinusoidSum
    drag : (N, 3) rho_i
    alpha : (N,) input bounds, m/s^2
    eso_bandwidth : (N, 3) rad/s
    ecbf_gains : (2,) K of (51)
    metric : (3,) diag (Lambda^-1)^2
    disturbance_bound : Delta_bar used by the filter, m/s^2 (the model's unless overridden)
    disturbance_model_bound : Delta_bar of the disturbance model (fan included), m/s^2
    disturbance_rate_bound : Delta-dot-bar, m/s^3
    eso_error_bound : zeta_1 (20), m/s^2;  eso_settle_time : T_1 (20), s
    fto_bound : fixed-time bound T_2 (34), corrected, per axis, s
    leader_accel_max : max ||r_j||_inf on a 1 ms grid, m/s^2
    steps, control_every, log_every : int
    unsafe_start : the pairs (and barriers) that start outside Lemma 2.5's invariant set,
        accepted with ``allow_unsafe_start`` (empty otherwise: such a start is refused)
    barriers : (K, STATIC_WIDTH) walls then obstacles (control.barriers)
    links : the link model between the followers (``[comms]``)
    """

    config: ScenarioConfig
    text: str
    graph: ContainmentGraph
    maneuver: LeaderManeuver
    disturbance: SinusoidSum
    fan: Fan
    drag: np.ndarray
    alpha: np.ndarray
    eso_bandwidth: np.ndarray
    initial_position: np.ndarray
    initial_velocity: np.ndarray
    fto_initial: np.ndarray
    ecbf_gains: np.ndarray
    metric: np.ndarray
    disturbance_bound: float
    disturbance_model_bound: float
    disturbance_rate_bound: float
    eso_error_bound: float
    eso_settle_time: float
    fto_bound: float
    leader_accel_max: float
    steps: int
    control_every: int
    log_every: int
    vehicle: VehicleParams | None = None
    attitude_every: int = 1
    unsafe_start: tuple[str, ...] = ()
    barriers: np.ndarray = field(default_factory=lambda: np.zeros((0, STATIC_WIDTH)))
    links: LinkSettings = LinkSettings()

    @property
    def name(self) -> str:
        return self.config.name

    @property
    def yaw(self) -> float:
        """Commanded yaw of the vehicles, rad (rigid-body and peer plants)."""
        cfg = self.config
        if cfg.plant == "rigid_body" and cfg.vehicle is not None:
            return float(np.radians(cfg.vehicle.yaw_deg))
        if cfg.plant == "rotorpy" and cfg.rotorpy is not None:
            return float(np.radians(cfg.rotorpy.yaw_deg))
        return 0.0

    @property
    def n_followers(self) -> int:
        return self.config.team.n_followers

    @cached_property
    def controller(self) -> TeamDesign:
        """The team's controller design (gains, graph weights, discretized ESO, ...),
        derived once."""
        return derive_team_design(self)

    @property
    def gravity(self) -> float:
        return float(self.config.team.gravity)

    @property
    def dt(self) -> float:
        """Plant step, s."""
        return float(self.config.time.dt_s)

    @property
    def integrator(self) -> str:
        return self.config.time.integrator

    @property
    def plant(self) -> str:
        return self.config.plant

    @property
    def ground(self) -> bool:
        """Ground contact at z = 0 (rigid body)."""
        vc = self.config.vehicle
        return bool(vc.ground) if self.config.plant == "rigid_body" and vc is not None else False

    @property
    def rotorpy(self) -> RotorPyConfig:
        """RotorPy's settings (defaults when the file has none)."""
        return self.config.rotorpy or RotorPyConfig()

    @property
    def control_dt(self) -> float:
        return self.config.time.dt_s * self.control_every
