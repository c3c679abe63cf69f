"""The Scenario: a frozen, validated scenario with everything derived from it, and the one
place where the file's values are read after loading (its fields and properties; the
configuration tree stays behind them). Built by :mod:`safehull.scenario.build`."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import NamedTuple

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
from safehull.log_layout import RESULT_BYTES_PER_FOLLOWER, log_samples
from safehull.plant.disturbance import Fan, SinusoidSum
from safehull.plant.rigid_body import VehicleParams
from safehull.scenario.design import derive_team_design


class RotorPySettings(NamedTuple):
    """What the RotorPy plant is built from (``[rotorpy]``)."""

    parameter_set: str  # a parameter set shipped with RotorPy, e.g. "hummingbird"
    overrides: dict  # parameters replaced in it
    aero: bool  # RotorPy's aerodynamic drag model on
    wind_kind: str | None  # a RotorPy wind model, or None
    wind_args: dict  # its arguments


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
    def rotorpy(self) -> RotorPySettings:
        """RotorPy's settings (defaults when the file has none), as plain data."""
        rc = self.config.rotorpy or RotorPyConfig()
        wind = rc.wind
        return RotorPySettings(
            rc.parameter_set, dict(rc.overrides), bool(rc.aero),
            None if wind is None else wind.kind, {} if wind is None else dict(wind.args),
        )  # fmt: skip

    @property
    def control_dt(self) -> float:
        """Control period, s (time.control_dt_s, a whole number of plant steps)."""
        return self.config.time.dt_s * self.control_every

    # The file's values every consumer reads, named once here: nothing after loading
    # reads the configuration tree itself.
    @property
    def description(self) -> str:
        return self.config.description

    @property
    def seed(self) -> int:
        return int(self.config.seed)

    @property
    def horizon(self) -> float:
        """Simulated (or flown) time, s."""
        return float(self.config.time.horizon_s)

    @property
    def log_samples(self) -> int:
        """Samples of the whole run's log (and result)."""
        return log_samples(self.steps, self.log_every)

    @property
    def result_bytes(self) -> int:
        """Bytes the result arrays of the whole run take in memory."""
        return self.log_samples * self.n_followers * RESULT_BYTES_PER_FOLLOWER

    @property
    def log_dt(self) -> float:
        """Log sampling period, s."""
        return float(self.log_every * self.dt)

    @property
    def team_mass(self) -> float:
        """Follower mass of the translational model, kg."""
        return float(self.config.team.mass_kg)

    @property
    def r_bar(self) -> float:
        """The leaders' acceleration bound assumed by the FTO, m/s^2."""
        return float(self.config.leaders.r_bar)

    @property
    def safety_enabled(self) -> bool:
        return bool(self.config.safety.enabled)

    @property
    def safe_distance(self) -> float:
        """D_s of (48), m."""
        return float(self.config.safety.safe_distance_m)

    @property
    def safety_method(self) -> str:
        """The filter: "ecbf" (the paper's), "hocbf", "braking", "apf", "bvc" or
        "centralized" (config.schema.SafetyConfig.method)."""
        return self.config.safety.method

    @property
    def stale_rows(self) -> str:
        """What the rows do with a message that is not this tick's (comms.stale_rows)."""
        return self.config.comms.stale_rows

    @property
    def allow_unsafe(self) -> bool:
        """A lost margin is reported (status unsafe) but does not fail the run."""
        return bool(self.config.safety.allow_unsafe)

    @property
    def downwash_scale(self) -> float:
        return float(self.config.safety.downwash_scale)

    @property
    def input_form(self) -> str:
        """What the box bounds: "acceleration" (a = u + g, erratum 5) or "literal" (u)."""
        return self.config.safety.input_form

    @property
    def sensing_max_speed(self) -> float:
        """The speed bound the sensing radius was checked for (inf: none), m/s."""
        return float(self.config.safety.sensing_max_speed_m_s or np.inf)

    @property
    def n_walls(self) -> int:
        """Walls come first among :attr:`barriers`, then the obstacles."""
        return len(self.config.safety.walls)

    @property
    def wall_specs(self) -> list[dict]:
        """The walls as given (for results and views)."""
        return [w.model_dump(exclude_none=True) for w in self.config.safety.walls]

    @property
    def obstacle_specs(self) -> list[dict]:
        return [o.model_dump() for o in self.config.safety.obstacles]

    @property
    def fto_mode(self) -> str:
        return self.config.observers.fto_mode

    @property
    def fto_settle_tolerance(self) -> float:
        return float(self.config.observers.fto_settle_tolerance)

    @property
    def transient(self) -> float | None:
        """Metrics after this time only (None: from the FTO's bound), s."""
        value = self.config.metrics.transient_s
        return None if value is None else float(value)
