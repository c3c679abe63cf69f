"""A validated scenario: TOML -> :class:`Scenario`, the design derived once.

Three rooms: :mod:`safehull.config` knows the file format (pydantic models, one line
``key: reason`` per problem in a :class:`ScenarioError`), :mod:`safehull.load` reads files
(shipped names, ``base =``, ``--set`` overrides, the resolved TOML), and this module checks
what only the whole scenario can tell (budgets, graph reachability, k2 > r_bar, a safe
start, dt against the observers, walls and obstacles) and derives everything the loop
needs (:attr:`Scenario.controller`).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from pydantic import ValidationError

from ._textio import shorten
from .checks import (  # noqa: F401 - re-exported: the budgets
    MAX_FOLLOWER_STEPS,
    MAX_LOG_BYTES,
    MAX_PAIRS,
    MAX_STEPS,
    _barrier_start,
    _barriers,
    _check_fto_step,
    _time_grid,
    _unsafe_start,
    _vehicle,
)
from .config import (  # noqa: F401 - re-exported: the file format and its errors
    FLOAT_RANGE,
    MAX_INT,
    MAX_PROBLEM_LINES,
    MAX_SHOWN_CHARS,
    LeadersConfig,
    MorphConfig,
    MoveConfig,
    RotateConfig,
    RotorPyConfig,
    SafetyConfig,
    ScenarioConfig,
    ScenarioError,
    TimeConfig,
    VelocityRampConfig,
    WeaveConfig,
    _pydantic_problems,
    _range_problems,
)
from .control.barriers import STATIC_WIDTH
from .control.ecbf import (
    INPUT_FORMS,
    MARGIN_MODES,
    downwash_metric,
    pole_placement_gains,
)
from .control.eso import eso_discretization, eso_error_bound, eso_settling_time
from .control.fto import FTO_MODES
from .control.team import TeamDesign, team_design
from .graph import (
    ContainmentGraph,
    GraphError,
    containment_graph,
    fixed_time_bound,
    generated_edges,
)
from .leaders import (
    LeaderManeuver,
    Morph,
    Move,
    Rotate,
    VelocityRamp,
    Weave,
    as_primitives,
    maneuver_conflicts,
    max_leader_acceleration,
)
from .load import (  # noqa: F401 - re-exported: reading files, bases and overrides
    MAX_FILE_BYTES,
    _looks_like_path,
    _read_source,
    resolve_bases,
    resolved_toml,
    set_override,
    shipped_scenarios,
)
from .plant.disturbance import Fan, SinusoidSum, fan_bounds, no_fan, sinusoid_sum
from .plant.rigid_body import VehicleParams
from .sensing import radius_needed

#: Largest omega * control_dt accepted: the sampled ESO needs its bandwidth well below
#: the sample rate (about 30 samples per time constant).
MAX_ESO_OMEGA_DT = 0.2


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
        return controller_params(self)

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


def controller_params(scenario: Scenario) -> TeamDesign:
    """The team's :class:`~safehull.control.team.TeamDesign`, derived once per scenario
    (see :attr:`Scenario.controller`): the simulator reads the design from here, not from
    the file's configuration."""
    cfg = scenario.config
    graph = scenario.graph
    phi, gamma = eso_discretization(scenario.eso_bandwidth, scenario.control_dt)
    oc, sc = cfg.observers, cfg.safety
    return team_design(
        graph.adjacency,
        graph.n_followers,
        eso_phi=phi,
        eso_gamma=gamma,
        eso_omega=np.ascontiguousarray(scenario.eso_bandwidth, dtype=float),
        eso_dt=float(scenario.control_dt),
        drag=np.ascontiguousarray(scenario.drag),
        gravity=np.array([0.0, 0.0, -cfg.team.gravity]),
        fto_k1=float(oc.fto_k1),
        fto_k2=float(oc.fto_k2),
        fto_exponent=float(oc.fto_exponent),
        fto_mode=FTO_MODES[oc.fto_mode],
        fto_boundary=float(oc.fto_boundary),
        k3=float(cfg.nominal.k3),
        k4=float(cfg.nominal.k4),
        safety_enabled=bool(sc.enabled),
        safe_distance=float(sc.safe_distance_m),
        metric=scenario.metric.copy(),
        gain_h=float(scenario.ecbf_gains[0]),
        gain_hdot=float(scenario.ecbf_gains[1]),
        alpha=scenario.alpha.astype(float).copy(),
        input_form=INPUT_FORMS[sc.input_form],
        margin_mode=MARGIN_MODES[sc.disturbance_margin],
        disturbance_bound=float(scenario.disturbance_bound),
        eso_error_bound=float(scenario.eso_error_bound),
        eso_settle_time=float(scenario.eso_settle_time),
        sensing_radius=float(sc.sensing_radius_m) if sc.sensing_radius_m else np.inf,
        barriers=np.ascontiguousarray(scenario.barriers),
    )


def _per_follower(value, n: int, key: str, problems, width: int | None = None) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if width is None:
        if arr.ndim == 0:
            return np.full(n, float(arr))
        if arr.shape != (n,):
            problems.append((key, f"needs one value or {n} (one per follower), got {arr.size}"))
            return np.full(n, float(arr.flat[0]) if arr.size else 1.0)
        return arr
    if arr.ndim == 1:
        return np.tile(arr, (n, 1))
    if arr.shape != (n, width):
        problems.append((key, f"needs one entry or {n} (one per follower), got {arr.shape[0]}"))
        return np.tile(arr[0], (n, 1))
    return arr


def _maneuver(cfg: LeadersConfig) -> LeaderManeuver:
    prims = []
    for p in cfg.maneuver:
        if isinstance(p, MoveConfig):
            prims.append(Move(p.start, p.end, tuple(p.delta)))
        elif isinstance(p, VelocityRampConfig):
            prims.append(VelocityRamp(p.start, p.end, tuple(p.velocity)))
        elif isinstance(p, WeaveConfig):
            prims.append(
                Weave(p.start, p.end, tuple(p.amplitude), p.frequency, p.phase, p.rise, p.fall)
            )
        elif isinstance(p, RotateConfig):
            prims.append(Rotate(p.start, p.end, float(np.radians(p.angle_deg)), tuple(p.axis)))
        else:
            prims.append(Morph(p.start, p.end, tuple(tuple(o) for o in p.shape)))
    # Keep the file order for error messages: conflicts refer to maneuver[k] indices.
    return LeaderManeuver(tuple(cfg.center), tuple(tuple(o) for o in cfg.shape), tuple(prims))


def build_scenario(
    config: ScenarioConfig,
    text: str = "",
    source: str = "scenario",
    allow_unsafe_start: bool = False,
) -> Scenario:
    """Check a parsed config as a whole and derive everything the engine needs.

    With ``allow_unsafe_start`` a start outside Lemma 2.5's invariant set is accepted and
    recorded in ``Scenario.unsafe_start`` (the run is then outside the guarantee).

    Raises
    ------
    ScenarioError
        Listing every problem found, one ``(key, reason)`` each.
    """
    problems: list[tuple[str, str]] = []
    cfg = config
    n = cfg.team.n_followers
    m = len(cfg.leaders.shape)
    if m < 1:
        problems.append(("leaders.shape", "at least one leader offset is needed"))

    # Time grid and budgets first: every later check may cost up to O(steps) or O(N log N).
    grid = _time_grid(cfg.time, n, problems, all_pairs=cfg.safety.sensing_radius_m is None)
    if grid is None:
        raise ScenarioError(problems, source)
    steps, control_dt, control_every, log_every = grid

    team = _team(cfg, problems)
    graph = None
    edges = _graph_edges(cfg, team, source, problems)
    try:  # Sec. 2.5
        if edges is not None and (edges or cfg.graph.generator is not None):
            graph = containment_graph(n, m, edges, cfg.graph.mirror_follower_edges)
    except GraphError as exc:
        problems.append(("graph.edges", str(exc)))
    maneuver, r_max = _leaders(cfg, problems)
    fto_initial = _observers(cfg, team.omega, control_dt, graph, maneuver, problems)
    _nominal(cfg, problems)
    metric, gains, barriers, unsafe_start = _safety(cfg, team, allow_unsafe_start, problems)
    disturbance, fan, delta_bar, delta_rate_bar = _disturbance(cfg, problems)
    used_bound = delta_bar if cfg.safety.disturbance_bound is None else cfg.safety.disturbance_bound
    vehicle, attitude_every = _vehicle(cfg, control_dt, problems)
    fto_bound = _fto_bound(cfg, graph, problems)
    _sensing(cfg, team, metric, used_bound, control_dt, problems)
    _comms(cfg, control_dt, problems)

    if problems:
        raise ScenarioError(problems, source)
    assert graph is not None and maneuver is not None
    omega_min = float(team.omega.min())
    return Scenario(
        config=cfg,
        text=text,
        graph=graph,
        maneuver=maneuver,
        disturbance=disturbance,
        fan=fan,
        drag=team.drag,
        alpha=team.alpha,
        eso_bandwidth=team.omega,
        initial_position=team.positions,
        initial_velocity=team.velocities,
        fto_initial=fto_initial,
        ecbf_gains=gains,
        metric=metric,
        disturbance_bound=float(used_bound),
        disturbance_model_bound=float(delta_bar),
        disturbance_rate_bound=delta_rate_bar,
        eso_error_bound=eso_error_bound(delta_rate_bar, omega_min),
        eso_settle_time=eso_settling_time(omega_min),
        fto_bound=float(fto_bound),
        leader_accel_max=r_max,
        steps=int(steps),
        control_every=int(control_every),
        log_every=int(log_every),
        vehicle=vehicle,
        attitude_every=attitude_every,
        unsafe_start=tuple(reason for _, reason in unsafe_start),
        barriers=barriers,
    )


class _Team(NamedTuple):
    positions: np.ndarray  # (N, 3)
    velocities: np.ndarray  # (N, 3)
    positions_ok: bool  # both had the right shape (the safe-start check needs them)
    drag: np.ndarray  # (N, 3)
    alpha: np.ndarray  # (N,)
    omega: np.ndarray  # (N, 3) ESO bandwidths


def _team(cfg: ScenarioConfig, problems) -> _Team:
    """The followers' initial state and per-follower constants."""
    n = cfg.team.n_followers
    formation = cfg.team.formation
    if (cfg.team.initial_position is None) == (formation is None):
        problems.append(("team.initial_position", "give initial_position or formation (one)"))
        positions = np.zeros((0, 3))
    elif formation is not None:
        positions = lattice_positions(n, formation.spacing_m, formation.center,
                                      formation.columns, formation.layers)  # fmt: skip
    else:
        positions = np.asarray(cfg.team.initial_position, float)
    positions_ok = positions.shape == (n, 3)
    if not positions_ok and len(positions):
        problems.append(
            (
                "team.initial_position",
                f"needs {n} positions (team.n_followers), got {len(positions)}",
            )
        )
        positions = np.zeros((n, 3))
    velocities = np.zeros((n, 3))
    if cfg.team.initial_velocity is not None:
        velocities = np.asarray(cfg.team.initial_velocity, float)
        if velocities.shape != (n, 3):
            problems.append(
                ("team.initial_velocity", f"needs {n} velocities, got {len(velocities)}")
            )
            velocities = np.zeros((n, 3))
            positions_ok = False
    drag = _per_follower(cfg.team.drag, n, "team.drag", problems, width=3)
    alpha = _per_follower(cfg.safety.alpha, n, "safety.alpha", problems)
    omega = np.broadcast_to(np.asarray(cfg.observers.eso_bandwidth, float), (n, 3)).copy()
    return _Team(positions, velocities, positions_ok, drag, alpha, omega)


def lattice_positions(n, spacing, center, columns=None, layers=1) -> np.ndarray:
    """(N, 3) start positions on a lattice (config.FormationConfig), m."""
    per_layer = math.ceil(n / layers)
    columns = columns or math.ceil(math.sqrt(per_layer))
    rows = math.ceil(per_layer / columns)
    k = np.arange(n)
    layer, rest = np.divmod(k, per_layer)
    row, column = np.divmod(rest, columns)
    grid = np.column_stack([column - (columns - 1) / 2, row - (rows - 1) / 2,
                            layer - (layers - 1) / 2]).astype(float)  # fmt: skip
    return np.asarray(center, float) + spacing * grid


def _graph_edges(cfg: ScenarioConfig, team: _Team, source: str, problems) -> list | None:
    """The graph's edges: as listed, plus the generator's (graph.generated_edges)."""
    edges = list(cfg.graph.edges)
    gen = cfg.graph.generator
    if gen is None:
        if not edges:
            problems.append(("graph.edges", "no edges (list them, or give graph.generator)"))
        return edges
    if not team.positions_ok:
        return None
    if gen.kind == "random_geometric" and gen.radius_m is None:
        problems.append(("graph.generator.radius_m", "random_geometric needs it"))
        return None
    if gen.kind == "file" and gen.path is None:
        problems.append(("graph.generator.path", "kind = 'file' needs the edge file"))
        return None
    path = None
    if gen.path is not None:
        path = Path(gen.path)
        if not path.is_absolute() and Path(source).parent.is_dir():
            beside = Path(source).parent / path
            path = beside if beside.exists() else path
    leaders = np.asarray(cfg.leaders.center, float) + np.asarray(cfg.leaders.shape, float)
    try:
        edges += generated_edges(gen.kind, team.positions, leaders, k=gen.k,
                                 radius=gen.radius_m, leader_links=gen.leader_links,
                                 weight=gen.weight, path=path,
                                 leader_weights=gen.leader_weights)  # fmt: skip
    except GraphError as exc:
        problems.append(("graph.generator", str(exc)))
        return None
    return edges


def _leaders(cfg: ScenarioConfig, problems) -> tuple[LeaderManeuver | None, float]:
    """The leaders' maneuver (5) and its largest acceleration, checked against r_bar;
    None when its primitives conflict (nothing that evaluates it can follow)."""
    n, m = cfg.team.n_followers, len(cfg.leaders.shape)
    maneuver = _maneuver(cfg.leaders)
    conflicts = maneuver_conflicts(maneuver)
    for text_problem in conflicts:
        key, _, reason = text_problem.partition(": ")
        problems.append((f"leaders.{key}", reason))
    if conflicts or m < 1:
        return None, 0.0
    maneuver = LeaderManeuver(maneuver.center, maneuver.shape, as_primitives(maneuver.primitives))
    r_max, r_t, r_j = max_leader_acceleration(maneuver, cfg.time.horizon_s)
    if r_max > cfg.leaders.r_bar:
        problems.append(
            (
                "leaders.r_bar",
                (
                    f"leader L{r_j + 1} ({n + r_j + 1}) accelerates "
                    f"at ||r||_inf = {r_max:.3f} m/s^2 "
                    f"(t = {r_t:.2f} s) > r_bar = {cfg.leaders.r_bar}; "
                    "slow the maneuver or raise "
                    "r_bar (and observers.fto_k2)"
                ),
            )
        )
    return maneuver, r_max


def _observers(cfg: ScenarioConfig, omega, control_dt, graph, maneuver, problems) -> np.ndarray:
    """The observers' conditions (Theorem 3.2, the ESO's sampling) and the FTO's initial
    estimates."""
    n = cfg.team.n_followers
    oc = cfg.observers
    if oc.fto_k2 <= cfg.leaders.r_bar:
        problems.append(
            (
                "observers.fto_k2",
                (f"= {oc.fto_k2} must exceed leaders.r_bar = {cfg.leaders.r_bar} (Theorem 3.2)"),
            )
        )
    omega_dt = float(omega.max()) * control_dt
    if omega_dt > MAX_ESO_OMEGA_DT:
        problems.append(
            (
                "observers.eso_bandwidth",
                (
                    f"omega * control_dt = {omega_dt:.3g} > "
                    f"{MAX_ESO_OMEGA_DT}: the control rate is "
                    "too slow for this ESO bandwidth; lower omega or time.control_dt_s"
                ),
            )
        )
    fto_initial = np.zeros((n, 3))
    if oc.fto_initial is not None:
        fto_initial = np.asarray(oc.fto_initial, float)
        if fto_initial.shape != (n, 3):
            problems.append(("observers.fto_initial", f"needs {n} velocities"))
            fto_initial = np.zeros((n, 3))
    if graph is not None and maneuver is not None:
        _check_fto_step(cfg, graph, maneuver, fto_initial, control_dt, problems)
    return fto_initial


def _nominal(cfg: ScenarioConfig, problems) -> None:
    """The nominal gains' conditions (42)."""
    nc = cfg.nominal
    if nc.k3 <= nc.nu1 / 2:
        problems.append(("nominal.k3", f"= {nc.k3} must exceed nu1/2 = {nc.nu1 / 2} (42)"))
    if nc.k4 <= nc.nu2 / 2:
        problems.append(("nominal.k4", f"= {nc.k4} must exceed nu2/2 = {nc.nu2 / 2} (42)"))


def _safety(cfg: ScenarioConfig, team: _Team, allow_unsafe_start: bool, problems):
    """The filter's metric, gains K (51) and static barriers, and what starts outside the
    invariant set (refused unless allowed)."""
    sc = cfg.safety
    metric = downwash_metric(sc.downwash_scale)
    gains = pole_placement_gains(sc.poles)
    barriers = _barriers(sc, metric, problems)
    unsafe_start: list[tuple[str, str]] = []
    if sc.enabled and team.positions_ok:
        pole = float(-min(sc.poles))
        x, v = team.positions, team.velocities
        unsafe_start = _unsafe_start(x, v, metric, sc.safe_distance_m, pole)
        unsafe_start += _barrier_start(barriers, x, v, pole, len(sc.walls))
        if not allow_unsafe_start:
            problems.extend(unsafe_start)
    if sc.enabled and sc.input_form == "literal" and np.any(team.alpha < cfg.team.gravity):
        problems.append(
            (
                "safety.alpha",
                (
                    "with input_form = 'literal' the bound "
                    "||u||_inf <= alpha needs alpha >= g "
                    f"= {cfg.team.gravity} to hover (u_z "
                    "carries gravity, DESIGN erratum 5)"
                ),
            )
        )
    return metric, gains, barriers, unsafe_start


def _sensing(cfg: ScenarioConfig, team: _Team, metric, disturbance_bound, control_dt, problems):
    """A sensing radius with a speed bound must be large enough for it (sensing.py)."""
    sc = cfg.safety
    if sc.sensing_max_speed_m_s is None:
        return
    if sc.sensing_radius_m is None:
        problems.append(("safety.sensing_max_speed_m_s", "needs safety.sensing_radius_m"))
        return
    v_bar = float(sc.sensing_max_speed_m_s)
    # ||a||_2 <= sqrt(3) ||a||_inf; the plant adds Delta and its drag -rho v
    a_bar = float(np.sqrt(3.0) * team.alpha.max() + disturbance_bound + team.drag.max() * v_bar)
    if sc.input_form == "literal":
        a_bar += cfg.team.gravity
    needed = radius_needed(v_bar, a_bar, metric, sc.safe_distance_m, float(-min(sc.poles)),
                           control_dt)  # fmt: skip
    if sc.sensing_radius_m < needed:
        problems.append((
            "safety.sensing_radius_m",
            f"= {sc.sensing_radius_m:g} m is below the {needed:.3g} m that speeds up to "
            f"{v_bar:g} m/s need (accelerations up to {a_bar:.3g} m/s^2, control period "
            f"{control_dt:g} s; docs/implementation-notes.md)",
        ))  # fmt: skip


#: The history of broadcasts a delayed or lossy link model keeps may take this much memory.
MAX_COMMS_HISTORY_BYTES = 2**30


def _comms(cfg: ScenarioConfig, control_dt: float, problems) -> None:
    """The link model's history (safehull.comms) must fit its memory budget."""
    from .comms import history_window

    cc = cfg.comms
    window = history_window(cc.delay_s, cc.jitter_s, cc.hold_s, control_dt)
    size = window * cfg.team.n_followers * 9 * 8
    if size > MAX_COMMS_HISTORY_BYTES and (cc.delay_s or cc.jitter_s or cc.loss):
        problems.append((
            "comms.hold_s",
            f"keeping {window} control samples of broadcasts ({size / 2**30:.3g} GiB) for "
            f"delay_s + jitter_s + hold_s exceeds {MAX_COMMS_HISTORY_BYTES / 2**30:g} GiB: "
            "shorten hold_s",
        ))  # fmt: skip


def _disturbance(cfg: ScenarioConfig, problems):
    """The disturbance model (16), the fan, and their bounds Delta_bar, Delta_dot_bar."""
    n = cfg.team.n_followers
    rng = np.random.default_rng(cfg.seed)
    dc = cfg.disturbance
    disturbance = sinusoid_sum(
        n,
        constant=dc.constant,
        sinusoids=[(s.amplitude, s.frequency, s.phase_multiplier) for s in dc.sinusoids],
        follower_phase_step=dc.follower_phase_step,
        follower_phase_offset=dc.follower_phase_offset,
        random_rms=None if dc.random is None else dc.random.rms,
        random_band=(0.1, 2.0) if dc.random is None else tuple(dc.random.band),
        random_components=16 if dc.random is None else dc.random.components,
        rng=rng,
    )
    if dc.random is not None and dc.random.band[1] <= dc.random.band[0]:
        problems.append(("disturbance.random.band", "needs [low, high] with low < high"))
    fan = no_fan()
    if dc.fan is not None:
        fc = dc.fan
        direction = np.asarray(fc.direction, float)
        if np.linalg.norm(direction) == 0.0:
            problems.append(("disturbance.fan.direction", "must not be zero"))
            direction = np.array([1.0, 0.0, 0.0])
        fan = Fan(
            True,
            np.asarray(fc.position, float),
            direction / np.linalg.norm(direction),
            float(fc.strength),
            float(fc.radius_m),
            float(fc.onset_m),
            np.array([g.amplitude for g in fc.gusts] or [0.0]),
            np.array([g.frequency for g in fc.gusts] or [0.0]),
            np.array([g.phase for g in fc.gusts] or [0.0]),
        )
    fan_bar, fan_rate_bar = fan_bounds(fan, dc.fan.speed_bound_mps if dc.fan else 0.0)
    delta_bar = disturbance.bound() + fan_bar
    delta_rate_bar = disturbance.rate_bound() + fan_rate_bar
    return disturbance, fan, delta_bar, delta_rate_bar


def _fto_bound(cfg: ScenarioConfig, graph, problems) -> float:
    """The fixed-time bound T2 (34) of this graph and these gains (inf without a graph)."""
    if graph is None:
        return np.inf
    oc = cfg.observers
    with np.errstate(all="ignore"):
        bound = fixed_time_bound(graph.t1, oc.fto_k1, oc.fto_k2, oc.fto_exponent, cfg.leaders.r_bar)
    if not math.isfinite(bound):
        problems.append(
            (
                "observers.fto_k1",
                "the fixed-time bound T2 (34) is not finite for these gains "
                "(fto_k1, fto_k2, fto_exponent) and this graph",
            )
        )
    return bound


def parse_scenario(
    text: str,
    source: str = "scenario",
    overrides: dict[str, Any] | None = None,
    allow_unsafe_start: bool = False,
    directory: Path | None = None,
) -> Scenario:
    """Parse and validate TOML text (see :func:`load_scenario`).

    ``directory`` is where a relative ``base`` file is looked for.
    """
    try:
        data = resolve_bases(tomllib.loads(text), source, directory)
        for key, value in (overrides or {}).items():
            set_override(data, key, value)
        config = ScenarioConfig.model_validate(data)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError([("(file)", f"invalid TOML: {shorten(exc, 200)}")], source) from None
    except ValidationError as exc:
        raise ScenarioError(_pydantic_problems(exc), source) from None
    except RecursionError:
        raise ScenarioError([("(file)", "arrays or tables nested too deeply")], source) from None
    problems = _range_problems(config.model_dump())
    if problems:
        raise ScenarioError(problems, source)
    return build_scenario(
        config, resolved_toml(config), source, allow_unsafe_start=allow_unsafe_start
    )


def load_scenario(
    path_or_name: str | Path,
    overrides: dict[str, Any] | None = None,
    allow_unsafe_start: bool = False,
) -> Scenario:
    """Load a scenario from a TOML file or by the name of a shipped one.

    Parameters
    ----------
    path_or_name : str or Path
        A path to a ``.toml`` file, or a shipped name such as ``"paper-ecbf"``. Anything
        that looks like a path must exist.
    overrides : dict, optional
        Dotted keys to replace before validation, e.g. ``{"time.horizon_s": 10.0}``.
    allow_unsafe_start : bool
        Accept a start outside Lemma 2.5's invariant set (reported, outside the guarantee).

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        One ``key: reason`` line per problem (at most ``MAX_PROBLEM_LINES``).
    """
    text, source = _read_source(path_or_name)
    directory = Path(source).parent if _looks_like_path(source) else None
    return parse_scenario(
        text, source, overrides, allow_unsafe_start=allow_unsafe_start, directory=directory
    )


def scenario_schema() -> dict:
    """JSON schema of the scenario file format."""
    return ScenarioConfig.model_json_schema()
