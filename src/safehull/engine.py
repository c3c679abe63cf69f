"""The compiled lock-step simulation loop (Sec. 4).

Per plant step: every ``control_every`` steps each follower's controller runs once on
the broadcast bus (zero-order hold in between); safety and input metrics are updated;
a sample is logged every ``log_every`` steps; the plant advances by RK4 or Euler. The
loop is one numba function over a range of steps, so the Python side only calls it
once per chunk (for a progress bar) and nothing runs in Python per step.

The engine knows blocks, not file formats: it reads a :class:`~safehull.scenario.Scenario`'s
derived design, never its file configuration. RotorPy's lock-step loop is in
:mod:`safehull.peer`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import NamedTuple

import numba as nb
import numpy as np

from .control.attitude import TILT_SATURATED, collective_thrust, desired_attitude
from .control.barriers import SEGMENT, static_margin
from .control.ecbf import ACCELERATION, barrier
from .control.follower import (
    FAILED,
    RELAXED,
    ControllerParams,
    follower_step,
    make_scratch,
)
from .counters import (  # noqa: F401 - re-exported: the loop's counters and end codes
    C_ATTITUDE_TICKS,
    C_COLLISION_STEPS,
    C_FIRST_COLLISION_T,
    C_FOLLOWER_TICKS,
    C_MAX_INPUT_VIOLATION,
    C_MAX_ROWS,
    C_MAX_SLACK,
    C_MIN_BODY_Z,
    C_MIN_MARGIN,
    C_MIN_MARGIN_PAIR,
    C_MIN_MARGIN_T,
    C_MIN_OBSTACLE,
    C_MIN_OBSTACLE_T,
    C_MIN_OBSTACLE_WHO,
    C_MIN_WALL,
    C_MIN_WALL_T,
    C_MIN_WALL_WHO,
    C_NONFINITE_T,
    C_QP_FAILED,
    C_QP_FALLBACK,
    C_QP_INFEASIBLE,
    C_QP_MODIFIED,
    C_THRUST_SATURATED,
    C_TILT_SATURATED,
    INTERRUPTED,
    N_COUNTERS,
    NONFINITE,
    OK,
)
from .leaders import leader_table, leaders_at
from .plant.disturbance import (
    fan_gust,
    fan_profile,
    make_oscillator,
    oscillator_advance,
    oscillator_reset,
    total_disturbance,
)
from .plant.rigid_body import (
    attitude_control,
    ground_contact,
    hover_rotor_speed,
    make_rigid_scratch,
    step_rigid_rk4,
    vehicle_params,
)
from .plant.translational import EULER, RK4, step_euler, step_rk4

TRANSLATIONAL = 0
RIGID_BODY = 1


class SimState(NamedTuple):
    """Mutable state carried between chunks (N followers)."""

    x: np.ndarray  # (N, 3) true position, m
    v: np.ndarray  # (N, 3) true velocity, m/s
    eso: np.ndarray  # (N, 3, 3) ESO states per axis [x_hat, v_hat, Delta_hat]
    vhat: np.ndarray  # (N, 3) FTO estimates, m/s
    bus_x: np.ndarray  # (N, 3) broadcast positions of the current period
    bus_v: np.ndarray  # (N, 3)
    bus_vhat: np.ndarray  # (N, 3)
    u: np.ndarray  # (N, 3) applied (held) command
    u_nominal: np.ndarray  # (N, 3)
    modified: np.ndarray  # (N,) bool, filter changed u_bar this period
    infeasible: np.ndarray  # (N,) bool, QP infeasible this period
    delta: np.ndarray  # (3, N, 3) Delta at t, t + dt/2, t + dt
    counters: np.ndarray  # (N_COUNTERS,)
    qp_modified: np.ndarray  # (N,) int64 periods with the command modified
    qp_infeasible: np.ndarray  # (N,) int64 infeasible periods
    leader_p: np.ndarray  # (M, 3) leaders at the current control sample
    leader_q: np.ndarray
    leader_r: np.ndarray
    R: np.ndarray  # (N, 3, 3) attitude, body to world (rigid body; identity otherwise)
    omega: np.ndarray  # (N, 3) body rates, rad/s
    rotors: np.ndarray  # (N, 4) rotor speeds, rad/s
    rotor_cmd: np.ndarray  # (N, 4) held rotor speed commands
    R_d: np.ndarray  # (N, 3, 3) desired attitude from (3)-(4)
    thrust: np.ndarray  # (N,) collective thrust command, N
    attitude_error: np.ndarray  # (3,) scratch


class SimLog(NamedTuple):
    """Decimated time series."""

    t: np.ndarray  # (T,)
    x: np.ndarray  # (T, N, 3)
    v: np.ndarray
    u: np.ndarray
    u_nominal: np.ndarray
    delta_hat: np.ndarray
    vhat: np.ndarray
    margin: np.ndarray  # (T, P) pairwise safety margins
    modified: np.ndarray  # (T, N) bool
    infeasible: np.ndarray  # (T, N) bool
    R: np.ndarray  # (T, N, 3, 3)
    thrust: np.ndarray  # (T, N)
    wall_margin: np.ndarray  # (T, N) each follower's clearance to its nearest wall, m
    obstacle_margin: np.ndarray  # (T, N) ... to its nearest obstacle, m (inf: none)


class Disturbance(NamedTuple):
    constant: np.ndarray
    amplitude: np.ndarray
    frequency: np.ndarray
    phase: np.ndarray
    fan: tuple  # plant.disturbance.Fan


@nb.njit(cache=True, _nrt=False)
def control_period(t, params, leaders, state, scratch, attitude, vehicle, yaw):
    """One control period of the whole team: leaders, bus snapshot, each follower's law.

    Compiled on its own (not inlined into the loop): inlining it saves ~10 % of the loop's
    time but costs ~10 s more compilation (measured: 0.080 s / 30 s against 0.092 s / 20 s
    for paper-ecbf).

    Every follower reads the same snapshot of the broadcast bus (taken here), so the order
    in which they are computed does not matter. With ``attitude`` the thrust direction and
    desired attitude (3)-(4) follow from each command. Returns False on a non-finite command.
    """
    n = state.x.shape[0]
    c = state.counters
    shift = params.input_form == ACCELERATION
    leaders_at(leaders, t, state.leader_p, state.leader_q, state.leader_r)
    for i in range(n):
        for d in range(3):
            state.bus_x[i, d] = state.x[i, d]
            state.bus_v[i, d] = state.v[i, d]
            state.bus_vhat[i, d] = state.vhat[i, d]
    worst_violation = 0.0
    finite = True
    for i in range(n):
        status, modified, slack, rows, fallback = follower_step(
            i, t, params, state.bus_x, state.bus_v, state.bus_vhat, state.leader_p,
            state.leader_q, state.eso, state.vhat, scratch, state.u[i], state.u_nominal[i],
        )  # fmt: skip
        for d in range(3):
            if not np.isfinite(state.u[i, d]):
                c[C_NONFINITE_T] = t
                finite = False
        state.modified[i] = modified
        state.infeasible[i] = status != 0
        c[C_FOLLOWER_TICKS] += 1
        if modified:
            c[C_QP_MODIFIED] += 1
            state.qp_modified[i] += 1
        if status == RELAXED:
            c[C_QP_INFEASIBLE] += 1
            state.qp_infeasible[i] += 1
        elif status == FAILED:
            c[C_QP_FAILED] += 1
            state.qp_infeasible[i] += 1
        if fallback:
            c[C_QP_FALLBACK] += 1
        c[C_MAX_SLACK] = max(c[C_MAX_SLACK], slack)
        c[C_MAX_ROWS] = max(c[C_MAX_ROWS], rows)
        if attitude:
            flags = desired_attitude(state.u[i], vehicle.mass, yaw, vehicle.tilt_max, state.R_d[i])
            if flags & TILT_SATURATED:
                c[C_TILT_SATURATED] += 1
        for d in range(3):
            a = state.u[i, d] + (params.gravity[d] if shift else 0.0)
            worst_violation = max(worst_violation, abs(a) - params.alpha[i])
    c[C_MAX_INPUT_VIOLATION] = max(c[C_MAX_INPUT_VIOLATION], worst_violation)
    return finite


@nb.njit(cache=True)
def barrier_metrics(k, t, barriers, state, log, logged, log_every, scratch):
    """Clearances of plant step k to walls and obstacles (control.barriers): the smallest
    of each kind with when and who in the counters, each follower's nearest in the log.

    Not inlined: in the loop of a run without barriers its code would cost ~20 % of the
    loop's time (measured) even though it never runs.
    """
    c = state.counters
    point, point_velocity = scratch.vec[8], scratch.vec[9]
    for i in range(state.x.shape[0]):
        nearest_wall = nearest_obstacle = np.inf
        for b in range(barriers.shape[0]):
            margin = static_margin(barriers[b], state.x[i], point, point_velocity)
            wall = int(barriers[b, 0]) <= SEGMENT
            slot = C_MIN_WALL if wall else C_MIN_OBSTACLE
            if margin < c[slot]:
                c[slot] = margin
                c[slot + 1] = t
                c[slot + 2] = i * barriers.shape[0] + b
            if wall:
                nearest_wall = min(nearest_wall, margin)
            else:
                nearest_obstacle = min(nearest_obstacle, margin)
        if logged:
            log.wall_margin[k // log_every, i] = nearest_wall
            log.obstacle_margin[k // log_every, i] = nearest_obstacle


@nb.njit(cache=True, inline="always")
def step_metrics(k, t, params, state, log, log_every, pair_i, pair_j, scratch):
    """Safety margins and collisions of plant step k (every step), and the log sample;
    with walls or obstacles also :func:`barrier_metrics`. ``scratch`` is the
    FollowerScratch (two of its vectors are free between control periods)."""
    n = state.x.shape[0]
    c = state.counters
    collided = False
    logged = k % log_every == 0
    ds = params.safe_distance
    # Compare h of (48) (a squared distance); square roots only for logs and new minima.
    best_h = (c[C_MIN_MARGIN] + ds) ** 2 - ds * ds  # inf before the first step
    for p in range(pair_i.shape[0]):
        h = barrier(state.x[pair_i[p]], state.x[pair_j[p]], params.metric, ds)
        if h < best_h:
            best_h = h
            c[C_MIN_MARGIN] = np.sqrt(h + ds * ds) - ds
            c[C_MIN_MARGIN_T] = t
            c[C_MIN_MARGIN_PAIR] = p
        if h < 0.0:
            collided = True
        if logged:
            log.margin[k // log_every, p] = np.sqrt(h + ds * ds) - ds
    if collided:
        c[C_COLLISION_STEPS] += 1
        if c[C_FIRST_COLLISION_T] < 0.0:
            c[C_FIRST_COLLISION_T] = t
    if params.barriers.shape[0] > 0:
        barrier_metrics(k, t, params.barriers, state, log, logged, log_every, scratch)
    if logged:
        s = k // log_every
        log.t[s] = t
        for i in range(n):
            log.modified[s, i] = state.modified[i]
            log.infeasible[s, i] = state.infeasible[i]
            for d in range(3):
                log.x[s, i, d] = state.x[i, d]
                log.v[s, i, d] = state.v[i, d]
                log.u[s, i, d] = state.u[i, d]
                log.u_nominal[s, i, d] = state.u_nominal[i, d]
                log.delta_hat[s, i, d] = state.eso[i, d, 2]
                log.vhat[s, i, d] = state.vhat[i, d]
                for e in range(3):
                    log.R[s, i, d, e] = state.R[i, d, e]
            log.thrust[s, i] = state.thrust[i]


@nb.njit(cache=True, inline="always")
def thrust_commands(vehicle, state):
    """Collective thrust of each vehicle for its command u and its current attitude."""
    c = state.counters
    for i in range(state.x.shape[0]):
        thrust, saturated = collective_thrust(
            state.u[i], vehicle.mass, state.R[i], vehicle.thrust_min, vehicle.thrust_max
        )
        state.thrust[i] = thrust
        c[C_ATTITUDE_TICKS] += 1
        if saturated:
            c[C_THRUST_SATURATED] += 1


@nb.njit(cache=True, _nrt=False)
def peer_step(
    k,
    t,
    control_every,
    log_every,
    params,
    leaders,
    state,
    log,
    scratch,
    pair_i,
    pair_j,
    vehicle,
    yaw,
):
    """For a plant stepped outside (a peer simulator): the controller's part of step k.

    The caller has written the measured x, v and attitude R into ``state``; this runs the
    control period when due, the metrics and the log, and the thrust commands. The caller
    then sends ``state.thrust`` and ``state.R_d`` to the vehicles. Returns False on a
    non-finite command.
    """
    if k % control_every == 0:
        if not control_period(t, params, leaders, state, scratch, True, vehicle, yaw):
            return False
    step_metrics(k, t, params, state, log, log_every, pair_i, pair_j, scratch)
    thrust_commands(vehicle, state)
    return True


@nb.njit(cache=True, _nrt=False)
def run_steps(
    k_start,
    k_end,
    steps,
    dt,
    control_every,
    log_every,
    integrator,
    params,
    dist,
    osc,
    leaders,
    state,
    log,
    scratch,
    pair_i,
    pair_j,
    plant,
    vehicle,
    attitude_every,
    yaw,
    ground,
    rigid_ws,
):
    """Run plant steps k_start <= k < k_end (k = steps logs the final state only).

    Compiled without numba's reference counting (``_nrt=False``): nothing in the loop
    allocates, every block is inlined, and the atomic refcount traffic on the arrays of
    the parameter tuples would otherwise cost more than the whole control law.

    Parameters
    ----------
    dist : Disturbance; osc : its Oscillator for the half step dt / 2, re-anchored here
    leaders : LeaderTable, evaluated at each control sample
    plant : TRANSLATIONAL (2) or RIGID_BODY (1) with ``vehicle`` (VehicleParams), its
        attitude loop every ``attitude_every`` steps tracking R_d of (3)-(4) at ``yaw``,
        ``ground`` contact at z = 0, and ``rigid_ws`` (RigidScratch)
    state : SimState, log : SimLog, scratch : FollowerScratch
    pair_i, pair_j : (P,) follower pairs for the metrics

    Returns
    -------
    code : OK, or NONFINITE if a state or command stopped being finite
    k : the step reached
    """
    n = state.x.shape[0]
    c = state.counters
    oscillator_reset(dist.frequency, dist.phase, osc, k_start * dt)
    for k in range(k_start, k_end):
        t = k * dt
        if k % control_every == 0:
            if not control_period(
                t, params, leaders, state, scratch, plant != TRANSLATIONAL, vehicle, yaw
            ):
                return NONFINITE, k
        step_metrics(k, t, params, state, log, log_every, pair_i, pair_j, scratch)

        if k >= steps:
            break
        # Delta at t is Delta at t + dt of the previous step: two new half-step points.
        oscillator_advance(dist.constant, dist.amplitude, osc, state.delta[1])
        oscillator_advance(dist.constant, dist.amplitude, osc, state.delta[2])
        if dist.fan.enabled:
            # The fan's field at the step's start position, its gusts at the stage times.
            fan = dist.fan
            gust_mid, gust_end = fan_gust(fan, t + 0.5 * dt), fan_gust(fan, t + dt)
            for i in range(n):
                w = fan.strength * fan_profile(fan, state.x[i])
                for e in range(3):
                    state.delta[1, i, e] += w * gust_mid * fan.direction[e]
                    state.delta[2, i, e] += w * gust_end * fan.direction[e]
        if plant == RIGID_BODY and k % attitude_every == 0:
            thrust_commands(vehicle, state)
            for i in range(n):
                attitude_control(
                    state.R[i],
                    state.omega[i],
                    state.R_d[i],
                    state.thrust[i],
                    vehicle,
                    state.attitude_error,
                    state.rotor_cmd[i],
                )
        for i in range(n):
            if plant == RIGID_BODY:
                step_rigid_rk4(
                    state.x[i],
                    state.v[i],
                    state.R[i],
                    state.omega[i],
                    state.rotors[i],
                    state.rotor_cmd[i],
                    vehicle,
                    params.gravity,
                    params.drag[i],
                    state.delta[0, i],
                    state.delta[1, i],
                    state.delta[2, i],
                    dt,
                    rigid_ws,
                )
                if ground:
                    ground_contact(state.x[i], state.v[i], state.R[i], state.omega[i])
                c[C_MIN_BODY_Z] = min(c[C_MIN_BODY_Z], state.R[i, 2, 2])
            elif integrator == RK4:
                step_rk4(
                    state.x[i],
                    state.v[i],
                    state.u[i],
                    params.gravity,
                    params.drag[i],
                    state.delta[0, i],
                    state.delta[1, i],
                    state.delta[2, i],
                    dt,
                )
            else:
                step_euler(
                    state.x[i],
                    state.v[i],
                    state.u[i],
                    params.gravity,
                    params.drag[i],
                    state.delta[0, i],
                    dt,
                )
            for d in range(3):
                state.delta[0, i, d] = state.delta[2, i, d]
                if not (np.isfinite(state.x[i, d]) and np.isfinite(state.v[i, d])):
                    c[C_NONFINITE_T] = t + dt
                    return NONFINITE, k + 1
    return OK, k_end


def initial_state(scenario) -> SimState:
    """State at t = 0. The ESO starts at the measurement: x_hat(0) = x(0), v_hat(0) = v(0),
    Delta_hat(0) = 0 (DESIGN erratum 15; from v_hat(0) = 0 a moving start breaks zeta_1
    after T_1)."""
    n = scenario.n_followers
    m = scenario.graph.n_leaders
    eso = np.zeros((n, 3, 3))
    eso[:, :, 0] = scenario.initial_position
    eso[:, :, 1] = scenario.initial_velocity
    delta = np.zeros((3, n, 3))
    delta[0] = total_disturbance(
        scenario.disturbance, scenario.fan, np.array([0.0]), scenario.initial_position[None]
    )[0]
    counters = np.zeros(N_COUNTERS)
    counters[C_MIN_MARGIN] = np.inf
    counters[C_FIRST_COLLISION_T] = -1.0
    counters[C_NONFINITE_T] = -1.0
    counters[C_MIN_BODY_Z] = 1.0
    counters[C_MIN_WALL] = counters[C_MIN_OBSTACLE] = np.inf
    counters[C_MIN_WALL_WHO] = counters[C_MIN_OBSTACLE_WHO] = -1.0
    vp = scenario.vehicle
    yaw = scenario.yaw
    R = np.tile(
        np.array(
            [[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0.0, 0.0, 1.0]]
        ),
        (n, 1, 1),
    )
    rotors = np.zeros((n, 4))
    thrust = np.zeros(n)
    if vp is not None:
        # Airborne vehicles start in hover, grounded ones at idle.
        hover = hover_rotor_speed(vp, scenario.gravity)
        grounded = scenario.initial_position[:, 2] <= 0.0
        rotors[:] = np.where(grounded, vp.rotor_speed_min, hover)[:, None]
        thrust[:] = np.where(grounded, vp.thrust_min, vp.mass * scenario.gravity)
    return SimState(
        x=scenario.initial_position.copy(),
        v=scenario.initial_velocity.copy(),
        eso=eso,
        vhat=scenario.fto_initial.copy(),
        bus_x=np.zeros((n, 3)),
        bus_v=np.zeros((n, 3)),
        bus_vhat=np.zeros((n, 3)),
        u=np.zeros((n, 3)),
        u_nominal=np.zeros((n, 3)),
        modified=np.zeros(n, dtype=np.bool_),
        infeasible=np.zeros(n, dtype=np.bool_),
        delta=delta,
        counters=counters,
        qp_modified=np.zeros(n, dtype=np.int64),
        qp_infeasible=np.zeros(n, dtype=np.int64),
        leader_p=np.zeros((m, 3)),
        leader_q=np.zeros((m, 3)),
        leader_r=np.zeros((m, 3)),
        R=R,
        omega=np.zeros((n, 3)),
        rotors=rotors,
        rotor_cmd=rotors.copy(),
        R_d=R.copy(),
        thrust=thrust,
        attitude_error=np.zeros(3),
    )


def empty_log(n_samples: int, n: int, n_pairs: int) -> SimLog:
    shape = (n_samples, n, 3)
    return SimLog(
        t=np.zeros(n_samples),
        x=np.zeros(shape),
        v=np.zeros(shape),
        u=np.zeros(shape),
        u_nominal=np.zeros(shape),
        delta_hat=np.zeros(shape),
        vhat=np.zeros(shape),
        margin=np.zeros((n_samples, max(n_pairs, 0))),
        modified=np.zeros((n_samples, n), dtype=np.bool_),
        infeasible=np.zeros((n_samples, n), dtype=np.bool_),
        R=np.zeros((n_samples, n, 3, 3)),
        thrust=np.zeros((n_samples, n)),
        wall_margin=np.full((n_samples, n), np.inf),
        obstacle_margin=np.full((n_samples, n), np.inf),
    )


class EngineRun(NamedTuple):
    """What :func:`run_engine` returns."""

    log: SimLog
    state: SimState
    code: int
    steps_done: int
    wall_time_s: float
    compile_time_s: float
    pairs: np.ndarray  # (P, 2) 0-based follower pairs


class _Setup(NamedTuple):
    params: ControllerParams
    state: SimState
    log: SimLog
    scratch: tuple
    leaders: tuple
    pairs: np.ndarray
    pair_i: np.ndarray
    pair_j: np.ndarray


def _setup(scenario) -> _Setup:
    """What every loop needs: controller parameters, initial state, empty log, scratch,
    the leaders' table and the follower pairs of the metrics."""
    n = scenario.n_followers
    pairs = np.array([(i, j) for i in range(n) for j in range(i + 1, n)], dtype=np.int64)
    pairs = pairs.reshape(-1, 2)
    return _Setup(
        scenario.controller, initial_state(scenario),
        empty_log(scenario.steps // scenario.log_every + 1, n, len(pairs)),
        make_scratch(n - 1 + len(scenario.barriers)), leader_table(scenario.maneuver), pairs,
        np.ascontiguousarray(pairs[:, 0]), np.ascontiguousarray(pairs[:, 1]),
    )  # fmt: skip


def run_engine(
    scenario,
    chunks: int = 50,
    progress: Callable[[float], None] | None = None,
    on_compile: Callable[[], None] | None = None,
) -> EngineRun:
    """Run a scenario through the compiled loop.

    Parameters
    ----------
    scenario : Scenario
    chunks : int
        The loop is called this many times (each a compiled range of steps), so that
        ``progress(fraction)`` can report; Python does no per-step work.
    on_compile : callable, optional
        Called before the first (compiling) call when no compiled code is cached.

    Returns
    -------
    EngineRun
    """
    from ._numba_cache import has_cached_engine

    if scenario.plant == "rotorpy":
        from .peer import run_peer

        return run_peer(scenario, progress=progress, on_compile=on_compile)
    steps = scenario.steps
    ce, le = scenario.control_every, scenario.log_every
    dt = scenario.dt
    integrator = RK4 if scenario.integrator == "rk4" else EULER
    d = scenario.disturbance
    dist = Disturbance(d.constant, d.amplitude, d.frequency, d.phase, scenario.fan)
    osc = make_oscillator(d, 0.5 * dt)
    params, state, log, scratch, leaders, pairs, pair_i, pair_j = _setup(scenario)

    if on_compile is not None and not has_cached_engine():
        on_compile()
    t0 = time.perf_counter()
    vp = scenario.vehicle
    rigid = vp is not None
    if not rigid:  # numba needs a typed VehicleParams; the translational loop never reads it
        vp = vehicle_params(
            1.0,
            [1, 1, 1],
            [[1, 1], [1, -1], [-1, -1], [-1, 1]],
            [1, -1, 1, -1],
            1.0,
            0.01,
            0.0,
            10.0,
            0.0,
            1.0,
            1.0,
            1.0,
        )
    plant = (RIGID_BODY if rigid else TRANSLATIONAL, vp, scenario.attitude_every, scenario.yaw,
             scenario.ground, make_rigid_scratch())  # fmt: skip
    loop_args = (steps, dt, ce, le, integrator, params, dist, osc, leaders, state, log, scratch,
                 pair_i, pair_j, *plant)  # fmt: skip
    run_steps(0, 0, *loop_args)
    compile_time = time.perf_counter() - t0

    # Chunks of at most ~20 000 steps: Ctrl-C is seen between two of them.
    chunks = max(1, chunks, steps // 20000)
    bounds = np.linspace(0, steps + 1, chunks + 1).round().astype(np.int64)
    code, k_reached = OK, 0
    wall = 0.0
    try:
        for k0, k1 in zip(bounds[:-1], bounds[1:], strict=True):
            if k1 <= k0:
                continue
            t0 = time.perf_counter()
            code, k_reached = run_steps(int(k0), int(k1), *loop_args)
            wall += time.perf_counter() - t0
            if progress is not None:
                progress(min(1.0, k1 / (steps + 1)))
            if code != OK:
                break
    except KeyboardInterrupt:
        # Raised between chunks (compiled code does not see signals): the chunk before
        # it finished, so the state and the log up to k_reached are consistent.
        code = INTERRUPTED
    if code != OK:
        kept = min(log.t.shape[0], (k_reached - 1) // le + 1 if k_reached > 0 else 0)
        log = SimLog(*(arr[:kept] for arr in log))
    return EngineRun(log, state, int(code), int(min(k_reached, steps)), wall, compile_time, pairs)
