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
from typing import Any

import numpy as np
from pydantic import ValidationError

from ._textio import shorten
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
from .control.barriers import STATIC_WIDTH, static_barrier_table, static_h_hdot
from .control.ecbf import (
    INPUT_FORMS,
    MARGIN_MODES,
    downwash_metric,
    pair_barriers,
    pole_placement_gains,
)
from .control.eso import eso_discretization, eso_error_bound, eso_settling_time
from .control.follower import ControllerParams
from .control.fto import FTO_MODES
from .graph import ContainmentGraph, GraphError, containment_graph, fixed_time_bound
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
from .plant.rigid_body import VehicleParams, vehicle_params

#: Largest omega * control_dt accepted: the sampled ESO needs its bandwidth well below
#: the sample rate (about 30 samples per time constant).
MAX_ESO_OMEGA_DT = 0.2


#: Budgets checked before anything costly: plant steps, follower-steps, logged bytes.
MAX_STEPS = 10**8
MAX_FOLLOWER_STEPS = 10**10
MAX_LOG_BYTES = 8 * 2**30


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
    def controller(self) -> ControllerParams:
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


def controller_params(scenario: Scenario) -> ControllerParams:
    """The team's :class:`ControllerParams`, derived once per scenario (see
    :attr:`Scenario.controller`): the simulator reads the design from here, not from the
    file's configuration."""
    cfg = scenario.config
    graph = scenario.graph
    phi, gamma = eso_discretization(scenario.eso_bandwidth, scenario.control_dt)
    oc, sc = cfg.observers, cfg.safety
    return ControllerParams(
        adjacency_ff=np.ascontiguousarray(graph.follower_adjacency),
        adjacency_fl=np.ascontiguousarray(graph.leader_adjacency),
        degree=graph.adjacency[: graph.n_followers].sum(axis=1),
        drag=np.ascontiguousarray(scenario.drag),
        gravity=np.array([0.0, 0.0, -cfg.team.gravity]),
        eso_phi=phi,
        eso_gamma=gamma,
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
        dt=float(scenario.control_dt),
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
    tc = cfg.time
    grid = _time_grid(tc, n, problems)
    if grid is None:
        raise ScenarioError(problems, source)
    steps, control_dt, control_every, log_every = grid

    positions = np.asarray(cfg.team.initial_position, float)
    positions_ok = positions.shape == (n, 3)
    if not positions_ok:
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

    # Graph (Sec. 2.5).
    graph = None
    try:
        graph = containment_graph(n, m, cfg.graph.edges, cfg.graph.mirror_follower_edges)
    except GraphError as exc:
        problems.append(("graph.edges", str(exc)))

    # Leaders (5).
    maneuver = _maneuver(cfg.leaders)
    conflicts = maneuver_conflicts(maneuver)
    for text_problem in conflicts:
        key, _, reason = text_problem.partition(": ")
        problems.append((f"leaders.{key}", reason))
    r_max = 0.0
    if not conflicts and m >= 1:
        maneuver = LeaderManeuver(
            maneuver.center, maneuver.shape, as_primitives(maneuver.primitives)
        )
        r_max, r_t, r_j = max_leader_acceleration(maneuver, tc.horizon_s)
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

    # Observers.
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
    if graph is not None and m >= 1 and not conflicts:
        _check_fto_step(cfg, graph, maneuver, fto_initial, control_dt, problems)

    # Nominal gains (42).
    nc = cfg.nominal
    if nc.k3 <= nc.nu1 / 2:
        problems.append(("nominal.k3", f"= {nc.k3} must exceed nu1/2 = {nc.nu1 / 2} (42)"))
    if nc.k4 <= nc.nu2 / 2:
        problems.append(("nominal.k4", f"= {nc.k4} must exceed nu2/2 = {nc.nu2 / 2} (42)"))

    # Safety.
    sc = cfg.safety
    metric = downwash_metric(sc.downwash_scale)
    gains = pole_placement_gains(sc.poles)
    barriers = _barriers(sc, metric, problems)
    unsafe_start: list[tuple[str, str]] = []
    if sc.enabled and positions_ok:
        pole = float(-min(sc.poles))
        unsafe_start = _unsafe_start(positions, velocities, metric, sc.safe_distance_m, pole)
        unsafe_start += _barrier_start(barriers, positions, velocities, pole, len(sc.walls))
        if not allow_unsafe_start:
            problems.extend(unsafe_start)
    if sc.enabled:
        if sc.input_form == "literal" and np.any(alpha < cfg.team.gravity):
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
    used_bound = delta_bar if sc.disturbance_bound is None else sc.disturbance_bound

    vehicle, attitude_every = _vehicle(cfg, control_dt, problems)
    fto_bound = np.inf
    if graph is not None:
        with np.errstate(all="ignore"):
            fto_bound = fixed_time_bound(
                graph.t1, oc.fto_k1, oc.fto_k2, oc.fto_exponent, cfg.leaders.r_bar
            )
        if not math.isfinite(fto_bound):
            problems.append(
                (
                    "observers.fto_k1",
                    "the fixed-time bound T2 (34) is not finite for these gains "
                    "(fto_k1, fto_k2, fto_exponent) and this graph",
                )
            )

    if problems:
        raise ScenarioError(problems, source)
    assert graph is not None
    omega_min = float(omega.min())
    return Scenario(
        config=cfg,
        text=text,
        graph=graph,
        maneuver=maneuver,
        disturbance=disturbance,
        fan=fan,
        drag=drag,
        alpha=alpha,
        eso_bandwidth=omega,
        initial_position=positions,
        initial_velocity=velocities,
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


#: The pairwise metrics and margin log of this version are O(N^2) in memory.
MAX_PAIRS = 5 * 10**6
#: Bytes logged per sample: per follower x, v, u, u_bar, Delta_hat, v_hat_d, R, thrust and
#: what the result derives from them (a, x_d, v_d, Delta); per pair one margin.
_LOG_BYTES_PER_FOLLOWER = 8 * (6 * 3 + 9 + 1 + 4 * 3) + 2
_LOG_BYTES_PER_PAIR = 8


def _time_grid(tc: TimeConfig, n: int, problems) -> tuple[int, float, int, int] | None:
    """(steps, control_dt, control_every, log_every), checked against the budgets.

    None (with the problem recorded) when a budget is exceeded: nothing costly may follow.
    """
    ratio = tc.horizon_s / tc.dt_s
    if not math.isfinite(ratio) or ratio > MAX_STEPS:
        problems.append(
            (
                "time.dt_s",
                f"horizon_s / dt_s = {ratio:.3g} plant steps, above the budget of "
                f"{MAX_STEPS:.0e}: use a larger dt_s or a shorter horizon_s",
            )
        )
        return None
    steps = round(ratio)
    if steps < 1:
        problems.append(("time.horizon_s", f"shorter than one step of dt_s = {tc.dt_s}"))
        return None
    if n * steps > MAX_FOLLOWER_STEPS:
        problems.append(
            (
                "team.n_followers",
                f"{n} followers x {steps} steps = {n * steps:.3g} follower-steps, above the "
                f"budget of {MAX_FOLLOWER_STEPS:.0e}",
            )
        )
        return None
    pairs = n * (n - 1) // 2
    if pairs > MAX_PAIRS:
        problems.append(
            (
                "team.n_followers",
                f"{n} followers make {pairs:.3g} pairs; the pairwise safety metrics of this "
                f"version are O(N^2) and take at most {MAX_PAIRS:.0e} pairs (N <= 3162)",
            )
        )
        return None
    if abs(steps * tc.dt_s - tc.horizon_s) > 1e-9 * tc.horizon_s:
        problems.append(("time.horizon_s", f"must be a whole number of dt_s = {tc.dt_s}"))
    control_dt = tc.control_dt_s if tc.control_dt_s is not None else tc.dt_s
    for key, value in (("time.control_dt_s", control_dt), ("time.log_dt_s", tc.log_dt_s)):
        if value > tc.horizon_s:
            problems.append((key, f"= {value:g} s is longer than horizon_s = {tc.horizon_s:g} s"))
            return None
    control_every = max(1, round(control_dt / tc.dt_s))
    if abs(control_every * tc.dt_s - control_dt) > 1e-9 * control_dt:
        problems.append(("time.control_dt_s", f"must be a whole multiple of dt_s = {tc.dt_s}"))
    log_every = max(1, round(tc.log_dt_s / tc.dt_s))
    if abs(log_every * tc.dt_s - tc.log_dt_s) > 1e-9 * tc.log_dt_s:
        problems.append(("time.log_dt_s", f"must be a whole multiple of dt_s = {tc.dt_s}"))
    if log_every % control_every:
        problems.append(
            (
                "time.log_dt_s",
                f"must be a whole multiple of control_dt_s = {control_dt} (logged commands "
                "are those of a control sample)",
            )
        )
    samples = steps // log_every + 1
    log_bytes = samples * (n * _LOG_BYTES_PER_FOLLOWER + pairs * _LOG_BYTES_PER_PAIR)
    if log_bytes > MAX_LOG_BYTES:
        problems.append(
            (
                "time.log_dt_s",
                f"the log would hold {log_bytes / 2**30:.3g} GiB ({samples} samples), above "
                f"the budget of {MAX_LOG_BYTES / 2**30:.0f} GiB: log less often",
            )
        )
        return None
    return int(steps), float(control_dt), int(control_every), int(log_every)


def _unsafe_start(positions, velocities, metric, safe_distance, pole) -> list[tuple[str, str]]:
    """Pairs outside Lemma 2.5's invariant set at t = 0, in O(N log N + pairs near).

    The ECBF keeps h >= 0 only from a start where the free response of its linear system
    stays safe: h(0) >= 0 and, for real poles -p1, -p2 (p the larger), h_dot(0) + p h(0) >= 0
    (DESIGN erratum 14). h of (48) is a squared distance, so only pairs closer than
    (V + sqrt(V^2 + p^2 D_s^2)) / p, V the largest closing speed, can fail: a k-d tree on
    Lambda^-1 x finds them.
    """
    from scipy.spatial import cKDTree

    scale = np.sqrt(metric)
    x = positions * scale
    w = velocities * scale
    closing = 2.0 * float(np.linalg.norm(w, axis=1).max(initial=0.0))
    radius = (closing + np.sqrt(closing**2 + (pole * safe_distance) ** 2)) / pole
    pairs = cKDTree(x).query_pairs(radius * (1.0 + 1e-9) + 1e-12, output_type="ndarray")
    if len(pairs) == 0:
        return []
    i, j = np.ascontiguousarray(pairs[:, 0]), np.ascontiguousarray(pairs[:, 1])
    h, hdot = np.empty(len(i)), np.empty(len(i))
    pair_barriers(positions, velocities, i, j, metric, safe_distance, h, hdot)
    bad = np.nonzero((h < 0.0) | (hdot + pole * h < 0.0))[0]
    order = bad[np.lexsort((j[bad], i[bad]))]
    out = []
    for k in order:
        a, b = int(i[k]) + 1, int(j[k]) + 1
        distance = float(np.sqrt(max(h[k] + safe_distance**2, 0.0)))
        if h[k] < 0.0:
            reason = (
                f"followers {a} and {b} start inside the unsafe set: ||Lambda^-1 x_ij|| = "
                f"{distance:.3f} m < D_s = {safe_distance} m (h(0) = {h[k]:.3g} m^2); the ECBF "
                "guarantee needs a safe start (Lemma 2.5)"
            )
        else:
            reason = (
                f"followers {a} and {b} start closing too fast for the ECBF (Lemma 2.5, "
                f"erratum 14): h(0) = {h[k]:.3g} m^2, h_dot(0) + {pole:g} h(0) = "
                f"{hdot[k] + pole * h[k]:.3g} m^2/s < 0; start slower or farther apart"
            )
        out.append(("team.initial_velocity" if h[k] >= 0.0 else "team.initial_position", reason))
    return out


def _barriers(sc: SafetyConfig, metric, problems) -> np.ndarray:
    """The walls and obstacles as the controller's static table, checked."""
    walls = []
    for k, wall in enumerate(sc.walls):
        key = f"safety.walls[{k}]"
        half_space = wall.normal is not None or wall.offset_m is not None
        segment = wall.start is not None or wall.end is not None
        if half_space == segment:
            problems.append((key, "give either normal and offset_m, or start and end"))
        elif half_space:
            if wall.normal is None or wall.offset_m is None:
                problems.append((key, "a half-space needs both normal and offset_m"))
            elif not np.linalg.norm(wall.normal) > 0.0:
                problems.append((f"{key}.normal", "must not be zero"))
            else:
                walls.append(("half_space", wall.normal, wall.offset_m))
        elif wall.start is None or wall.end is None:
            problems.append((key, "a wall segment needs both start and end"))
        elif np.allclose(wall.start, wall.end):
            problems.append((f"{key}.end", "must differ from start"))
        else:
            walls.append(("segment", wall.start, wall.end, 0.5 * wall.thickness_m))
    obstacles = [(o.kind, o.center, o.radius_m) for o in sc.obstacles]
    return static_barrier_table(walls, obstacles, sc.safe_distance_m, metric)


def _barrier_start(barriers, positions, velocities, pole, n_walls) -> list[tuple[str, str]]:
    """Followers that start inside a wall or an obstacle, or closing on one too fast for
    the ECBF (Lemma 2.5: h(0) >= 0 and h_dot(0) + p h(0) >= 0, as for pairs)."""
    out = []
    point, point_velocity = np.zeros(3), np.zeros(3)
    for i in range(positions.shape[0]):
        for b in range(barriers.shape[0]):
            h, hdot = static_h_hdot(barriers[b], positions[i], velocities[i], point, point_velocity)
            if h >= 0.0 and hdot + pole * h >= 0.0:
                continue
            what = f"wall {b + 1}" if b < n_walls else f"obstacle {b - n_walls + 1}"
            if h < 0.0:
                reason = f"follower {i + 1} starts inside {what} (h(0) = {h:.3g})"
            else:
                reason = (
                    f"follower {i + 1} starts closing on {what} too fast for the ECBF "
                    f"(Lemma 2.5): h_dot(0) + {pole:g} h(0) = {hdot + pole * h:.3g} < 0"
                )
            key = "team.initial_position" if h < 0.0 else "team.initial_velocity"
            out.append((key, reason))
            if len(out) > 100:  # bounded: the message shows at most a few dozen anyway
                return out
    return out


def _vehicle(cfg, control_dt, problems) -> tuple[VehicleParams | None, int]:
    """The rigid-body vehicle of a scenario, checked; (None, 1) for the translational plant."""
    if cfg.plant == "rotorpy":
        return _rotorpy_vehicle(cfg, control_dt, problems), 1
    if cfg.rotorpy is not None:
        problems.append(("rotorpy", "only used with plant = 'rotorpy'"))
    vc = cfg.vehicle
    if cfg.plant != "rigid_body":
        if vc is not None:
            problems.append(("vehicle", "only used with plant = 'rigid_body'"))
        return None, 1
    if vc is None:
        problems.append(("vehicle", "required with plant = 'rigid_body' (inertia, rotors...)"))
        return None, 1
    dt = cfg.time.dt_s
    if cfg.time.integrator != "rk4":
        problems.append(
            ("time.integrator", "the rigid-body plant integrates with RK4 (RKMK4 on SO(3)) only")
        )
    attitude_dt = vc.attitude_dt_s if vc.attitude_dt_s is not None else dt
    attitude_every = max(1, round(attitude_dt / dt))
    if abs(attitude_every * dt - attitude_dt) > 1e-9 * attitude_dt:
        problems.append(("vehicle.attitude_dt_s", f"must be a whole multiple of dt_s = {dt}"))
    if attitude_dt > control_dt + 1e-12:
        problems.append(
            (
                "vehicle.attitude_dt_s",
                "the attitude loop must run at least as often as the position controller",
            )
        )
    d = vc.arm_length_m / np.sqrt(2.0)
    params = vehicle_params(
        mass=cfg.team.mass_kg,
        inertia=vc.inertia,
        rotor_xy=[[d, d], [d, -d], [-d, -d], [-d, d]],
        rotor_dir=vc.rotor_directions,
        k_thrust=vc.k_thrust,
        k_moment=vc.k_moment,
        rotor_speed_min=vc.rotor_speed_min,
        rotor_speed_max=vc.rotor_speed_max,
        motor_tau=vc.motor_tau_s,
        kp_att=vc.kp_att,
        kd_att=vc.kd_att,
        tilt_max=np.radians(vc.tilt_max_deg),
    )
    weight = cfg.team.mass_kg * cfg.team.gravity
    if params.thrust_max <= 1.2 * weight:
        problems.append(
            (
                "vehicle.rotor_speed_max",
                (
                    f"the rotors give at most {params.thrust_max:.2f} "
                    f"N for a weight of {weight:.2f} "
                    "N; a vehicle needs some 20 % or more above hover to be controllable"
                ),
            )
        )
    if vc.rotor_speed_min >= vc.rotor_speed_max:
        problems.append(("vehicle.rotor_speed_min", "must be below rotor_speed_max"))
    if params.thrust_min >= weight:
        problems.append(("vehicle.rotor_speed_min", "the idle thrust alone lifts the vehicle"))
    _check_eso_below_attitude_loop(cfg, params, problems)
    if float(np.max(params.kd_att)) * attitude_dt >= 1.0:
        problems.append(
            (
                "vehicle.kd_att",
                (
                    "kd_att * attitude_dt = "
                    f"{float(np.max(params.kd_att)) * attitude_dt:.3g} >= 1: the "
                    "sampled attitude loop would be unstable; run it faster or lower the gain"
                ),
            )
        )
    return params, int(attitude_every)


def _check_eso_below_attitude_loop(cfg, params: VehicleParams, problems) -> None:
    """An ESO faster than the attitude loop takes its lag for a disturbance and fights it
    (docs/plants.md: with omega = 20 rad/s against sqrt(kp_att) = 17 rad/s the rigid-body
    Case 2 drifts by tens of metres). Refuse omega > 0.7 sqrt(kp_att)."""
    attitude_bandwidth = float(np.sqrt(min(params.kp_att[0], params.kp_att[1])))
    omega_max = float(np.max(cfg.observers.eso_bandwidth))
    if omega_max > 0.7 * attitude_bandwidth:
        problems.append(
            (
                "observers.eso_bandwidth",
                (
                    f"= {omega_max:g} rad/s is not below the "
                    "attitude loop's bandwidth sqrt(kp_att) "
                    f"= {attitude_bandwidth:.1f} rad/s (limit 0.7 x): the ESO would take the "
                    "attitude lag for a disturbance and fight "
                    "it; lower the ESO bandwidth or raise "
                    "kp_att"
                ),
            )
        )


def _rotorpy_vehicle(cfg, control_dt, problems) -> VehicleParams | None:
    """The vehicle of a RotorPy parameter set, checked against the scenario."""
    from .plant.rotorpy_plant import (
        ROTORPY_GRAVITY,
        RotorPyMissingError,
        rotorpy_parameter_set,
        vehicle_from_rotorpy,
    )

    rc = cfg.rotorpy or RotorPyConfig()
    if cfg.vehicle is not None:
        problems.append(
            ("vehicle", "the rotorpy plant takes its vehicle from rotorpy.parameter_set")
        )
    try:
        quad = rotorpy_parameter_set(rc.parameter_set, rc.overrides)
    except RotorPyMissingError as exc:
        problems.append(("plant", str(exc)))
        return None
    except KeyError as exc:
        problems.append(("rotorpy.overrides", str(exc.args[0])))
        return None
    except ValueError as exc:
        problems.append(("rotorpy.parameter_set", str(exc)))
        return None
    if abs(cfg.team.gravity - ROTORPY_GRAVITY) > 1e-12:
        problems.append(("team.gravity", f"RotorPy's gravity is fixed at {ROTORPY_GRAVITY}"))
    if abs(cfg.team.mass_kg - quad["mass"]) > 1e-12:
        problems.append(
            (
                "team.mass_kg",
                f"= {cfg.team.mass_kg} but RotorPy's '{rc.parameter_set}' weighs {quad['mass']} kg",
            )
        )
    if rc.wind is not None:
        from .plant.rotorpy_plant import rotorpy_wind

        try:
            rotorpy_wind(rc.wind.kind, rc.wind.args, 1)
        except (ValueError, TypeError) as exc:
            problems.append(("rotorpy.wind", str(exc)))
        if not rc.aero:
            problems.append(
                (
                    "rotorpy.wind",
                    "RotorPy's wind acts through its aerodynamics: set rotorpy.aero = true",
                )
            )
    params = vehicle_from_rotorpy(quad, np.radians(rc.tilt_max_deg))
    _check_eso_below_attitude_loop(cfg, params, problems)
    return params


def _check_fto_step(cfg, graph, maneuver, fto_initial, control_dt, problems) -> None:
    """Erratum 10: explicit Euler of k1 sig^a(e) needs a k1 lambda_max |e|^(a-1) dt < 1.

    |e| is bounded through the FTO's Lyapunov function (26): V_1 does not grow, so
    ||e|| <= lambda_max sqrt(lambda_max / lambda_min) ||v_tilde_d(0)|| per axis.
    """
    from .leaders import evaluate_leaders

    oc = cfg.observers
    _, q0, _ = evaluate_leaders(maneuver, np.array([0.0]))
    v_d0 = graph.weights @ q0[0]
    error0 = fto_initial - v_d0
    bound = (
        graph.lambda_max
        * np.sqrt(graph.lambda_max / graph.lambda_min)
        * float(np.linalg.norm(error0, axis=0).max())
    )
    bound = max(bound, float(np.abs(graph.t1 @ fto_initial + graph.t2 @ q0[0]).max()))
    gain = oc.fto_exponent * oc.fto_k1 * graph.lambda_max * bound ** (oc.fto_exponent - 1.0)
    if gain * control_dt >= 1.0:
        problems.append(
            (
                "time.control_dt_s",
                (
                    "too coarse for the FTO: a k1 lambda_max "
                    f"|e|^(a-1) dt = {gain * control_dt:.3g} "
                    ">= 1 with the initial observer error |e| "
                    f"<= {bound:.3g} m/s; explicit Euler of "
                    "(24) would diverge (DESIGN erratum 10). "
                    "Use a smaller control_dt_s, a smaller "
                    "fto_k1, or start observers.fto_initial "
                    "closer to the leaders' velocity"
                ),
            )
        )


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
