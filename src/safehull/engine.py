"""The compiled lock-step simulation loop (Sec. 4).

Per plant step: every ``control_every`` steps the team tick (:mod:`safehull.control.team`)
runs every follower's law once on the broadcast bus (zero-order hold in between); the
recorder counts and logs (:mod:`safehull.recorder`); the plant advances. The loop is one
numba function over a range of steps, so Python only calls it once per chunk (for a
progress bar) and nothing runs in Python per step.

Its state has three owners (:class:`SimState`): the plant's true state, the controllers'
state and commands with the bus they broadcast, and the recorder. The plant is chosen
once at setup by its type (:class:`PointMassRK4`, :class:`PointMassEuler`,
:class:`RigidBody`; :class:`PeerVehicles` for a plant stepped outside): the loop is
compiled for that type, with no per-step branch on the plant.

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

from .comms import deliver, make_comms, measure
from .control.follower import make_scratch
from .control.messages import make_heard
from .control.team import TeamDesign, all_others, make_report, tick_follower
from .counters import (  # noqa: F401 - re-exported: the loop's counters and end codes
    C_NONFINITE_T,
    C_SENSING_OVERFLOW,
    C_SENSING_SPEED,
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
from .plant.rigid_body import hover_rotor_speed, make_rigid_scratch
from .plants import (  # noqa: F401 - re-exported: the plant types
    PeerVehicles,
    PointMassEuler,
    PointMassRK4,
    RigidBody,
    advance_plant,
    command_attitude,
    thrust_commands,
)
from .recorder import (
    Recorder,
    SimLog,
    barrier_metrics,
    clear_log,
    empty_log,
    log_sample,
    make_recorder,
    pair_metrics,
    record_tick,
    truncate_log,
)
from .sensing import SKIN, fastest_speed, refresh_candidates

# --- State, in three parts. -------------------------------------------------------------


class PlantState(NamedTuple):
    """The vehicles' true state (N followers)."""

    x: np.ndarray  # (N, 3) position, m
    v: np.ndarray  # (N, 3) velocity, m/s
    delta: np.ndarray  # (3, N, 3) Delta at t, t + dt/2, t + dt, m/s^2
    R: np.ndarray  # (N, 3, 3) attitude, body to world (rigid body; identity otherwise)
    omega: np.ndarray  # (N, 3) body rates, rad/s
    rotors: np.ndarray  # (N, 4) rotor speeds, rad/s
    rotor_cmd: np.ndarray  # (N, 4) held rotor speed commands
    attitude_error: np.ndarray  # (3,) scratch


class ControllerState(NamedTuple):
    """The controllers' own states, their commands and the last tick's outcomes."""

    eso: np.ndarray  # (N, 3, 3) ESO states per axis [x_hat, v_hat, Delta_hat]
    vhat: np.ndarray  # (N, 3) FTO estimates, m/s
    u: np.ndarray  # (N, 3) applied (held) command, m/s^2
    u_nominal: np.ndarray  # (N, 3)
    R_d: np.ndarray  # (N, 3, 3) desired attitude from (3)-(4)
    thrust: np.ndarray  # (N,) collective thrust command, N
    report: tuple  # control.team.TeamReport of the last tick


class Bus(NamedTuple):
    """What is broadcast for the current control period."""

    x: np.ndarray  # (N, 3) measured positions
    v: np.ndarray  # (N, 3)
    vhat: np.ndarray  # (N, 3) FTO estimates
    leader_p: np.ndarray  # (M, 3) leaders at the current control sample
    leader_q: np.ndarray
    leader_r: np.ndarray  # their accelerations (the leader script's; no follower reads it)


class SimState(NamedTuple):
    plant: PlantState
    controller: ControllerState
    bus: Bus
    recorder: Recorder


class Team(NamedTuple):
    """The controllers' fixed parts: design, sensing candidates, inbox and scratch."""

    design: TeamDesign
    sensed_ptr: np.ndarray  # (N + 1,) CSR sensing candidates
    sensed_index: np.ndarray
    heard: tuple  # control.messages.Heard
    scratch: tuple  # control.follower.FollowerScratch
    grid: bool  # a finite sensing radius: candidates from the grid every control period
    grid_cells: np.ndarray  # (N, 3) int64 scratch of sensing.grid_candidates
    grid_keys: np.ndarray  # (N,) int64, the same
    grid_order: np.ndarray
    grid_sorted: np.ndarray
    grid_anchor: np.ndarray  # (N, 3) positions at the last build of the lists
    grid_state: np.ndarray  # (3,) int64: built, entries needed, builds
    max_speed: float  # v_bar the radius was checked for (inf: none), m/s


class Clock(NamedTuple):
    steps: int  # plant steps of the run
    dt: float  # plant step, s
    control_every: int  # plant steps per control period
    control_dt: float  # control period, s
    log_every: int  # plant steps per log sample
    log_base: int  # the sample that row 0 of the log holds (a streamed log's chunk), else 0


class World(NamedTuple):
    """What acts on the team from outside: Delta(t, x) and the leaders' script."""

    constant: np.ndarray
    amplitude: np.ndarray
    frequency: np.ndarray
    phase: np.ndarray
    fan: tuple  # plant.disturbance.Fan
    oscillator: tuple  # its Oscillator for the half step dt / 2, re-anchored every RESYNC_STEPS
    leaders: tuple  # LeaderTable
    comms: tuple  # safehull.comms.Comms: delays, losses and noise between the followers


# --- The loop. --------------------------------------------------------------------------


@nb.njit(cache=True, inline="always")
def control_period(t, sample, clock, plant, world, team, state):
    """Control sample ``sample`` at time t: the leaders now, the broadcast (the measured
    state, :func:`safehull.comms.measure`), the sensing lists, every follower's law on
    what it holds of the others (:func:`safehull.comms.deliver`; the bus itself with ideal
    links), the outcomes counted, and (for a plant with attitude) the attitude map
    (3)-(4). Returns False on a non-finite command.

    Inlined into the loop. Compiled on its own, its call would pass every array of the
    team's design, inbox, scratch and state (about 90) on each period: measured, that
    call made paper-ecbf 1.6x slower (187 against 117 ms) than inlining, which costs
    ~15 s more compilation per plant type.
    """
    ps, ctrl, bus, rec = state
    comms = world.comms
    leaders_at(world.leaders, t, bus.leader_p, bus.leader_q, bus.leader_r)
    measure(comms, sample, ps.x, ps.v, ctrl.vhat, bus.x, bus.v, bus.vhat)
    if team.grid:  # the sensors: who is within the radius now (a superset: Verlet lists)
        radius = team.design.sensing_radius
        needed = refresh_candidates(
            bus.x, team.design.metric, radius, SKIN * radius, team.grid_anchor,
            team.grid_state, team.sensed_ptr, team.sensed_index, team.grid_cells,
            team.grid_keys, team.grid_order, team.grid_sorted,
        )  # fmt: skip
        if needed > team.sensed_index.shape[0]:
            rec.counters[C_SENSING_OVERFLOW] += 1
        if fastest_speed(bus.v) > team.max_speed:
            rec.counters[C_SENSING_SPEED] += 1
    design = team.design
    for i in range(bus.x.shape[0]):
        if comms.active:
            deliver(comms, sample, i, design, team.sensed_ptr, team.sensed_index, bus.x, bus.v,
                    bus.vhat, rec.counters)  # fmt: skip
            heard_x, heard_v, heard_vhat = comms.inbox_x, comms.inbox_v, comms.inbox_vhat
        else:
            heard_x, heard_v, heard_vhat = bus.x, bus.v, bus.vhat
        tick_follower(
            i, t, clock.control_dt, design, heard_x, heard_v, heard_vhat, bus.leader_p,
            bus.leader_q, team.sensed_ptr, team.sensed_index, ctrl.eso, ctrl.vhat, team.heard,
            team.scratch, ctrl.u, ctrl.u_nominal, ctrl.report,
        )  # fmt: skip
    finite = record_tick(t, design, ctrl.report, ctrl.u, rec)
    command_attitude(plant, ctrl, rec.counters)
    return finite


@nb.njit(cache=True, inline="always")
def step_metrics(k, t, clock, team, state, log):
    """Safety margins and collisions of plant step k (every step), and the log sample
    (into row k // log_every - log_base)."""
    ps, ctrl, _, rec = state
    design = team.design
    logged = k % clock.log_every == 0
    row = k // clock.log_every - clock.log_base
    pair_metrics(t, ps.x, design.metric, design.safe_distance, rec, log, logged, row,
                 team.sensed_ptr, team.sensed_index, team.grid)  # fmt: skip
    if design.barriers.shape[0] > 0:
        point, point_velocity = team.scratch.vec[8], team.scratch.vec[9]
        barrier_metrics(t, design.barriers, ps.x, rec, log, logged, row, point,
                        point_velocity)  # fmt: skip
    if logged:
        log_sample(row, t, ps, ctrl, log)


@nb.njit(cache=True, inline="always")
def advance_disturbance(t, dt, world, ps):
    """Delta at t is Delta at t + dt of the previous step: the two new half-step points."""
    oscillator_advance(world.constant, world.amplitude, world.oscillator, ps.delta[1])
    oscillator_advance(world.constant, world.amplitude, world.oscillator, ps.delta[2])
    fan = world.fan
    if fan.enabled:
        # The fan's field at the step's start position, its gusts at the stage times.
        gust_mid, gust_end = fan_gust(fan, t + 0.5 * dt), fan_gust(fan, t + dt)
        for i in range(ps.x.shape[0]):
            w = fan.strength * fan_profile(fan, ps.x[i])
            for e in range(3):
                ps.delta[1, i, e] += w * gust_mid * fan.direction[e]
                ps.delta[2, i, e] += w * gust_end * fan.direction[e]


#: Plant steps between two exact re-anchorings of the disturbance's rotating phasors.
RESYNC_STEPS = 1024


@nb.njit(cache=True, _nrt=False, nogil=True)
def run_steps(k_start, k_end, clock, plant, world, team, state, log):
    """Run plant steps k_start <= k < k_end (k = steps logs the final state only).

    Compiled without numba's reference counting (``_nrt=False``): nothing in the loop
    allocates, and the atomic refcount traffic on the arrays of the parameter tuples
    would otherwise cost more than the whole control law. Compiled once per plant type.
    It releases the GIL (``nogil``): runs in threads of one process proceed in parallel.

    Returns
    -------
    code : OK, or NONFINITE if a state or command stopped being finite
    k : the step reached
    """
    ps = state.plant
    c = state.recorder.counters
    dt = clock.dt
    # The disturbance's phasors are re-anchored to exact values every RESYNC_STEPS steps,
    # wherever the chunks start, so the run does not depend on how it was cut into chunks
    # (a streamed log's chunks equal one call's). A chunk that resumes where the last one
    # stopped goes on from the phasors as they are; any other start is brought there from
    # the last anchor (2 half steps a step: O(N RESYNC_STEPS), once).
    osc = world.oscillator
    if osc.at_step[0] != k_start:
        anchor = k_start - k_start % RESYNC_STEPS
        oscillator_reset(world.frequency, world.phase, osc, anchor * dt)
        for _ in range(2 * (k_start - anchor)):
            oscillator_advance(world.constant, world.amplitude, osc, ps.delta[1])
        osc.at_step[0] = k_start
    for k in range(k_start, k_end):
        t = k * dt
        if k % RESYNC_STEPS == 0:
            oscillator_reset(world.frequency, world.phase, osc, t)
        if k % clock.control_every == 0:
            if not control_period(t, k // clock.control_every, clock, plant, world, team, state):
                return NONFINITE, k
        step_metrics(k, t, clock, team, state, log)
        if k >= clock.steps:
            break
        advance_disturbance(t, dt, world, ps)
        osc.at_step[0] = k + 1
        advance_plant(plant, k, dt, ps, state.controller, c)
        for i in range(ps.x.shape[0]):
            for d in range(3):
                ps.delta[0, i, d] = ps.delta[2, i, d]
                if not (np.isfinite(ps.x[i, d]) and np.isfinite(ps.v[i, d])):
                    c[C_NONFINITE_T] = t + dt
                    return NONFINITE, k + 1
    return OK, k_end


@nb.njit(cache=True, _nrt=False, nogil=True)
def peer_step(k, t, clock, plant, world, team, state, log):
    """For a plant stepped outside (a peer simulator): the controller's part of step k.

    The caller has written the measured x, v and attitude R into ``state.plant``; this
    runs the control period when due, the metrics and the log, and the thrust commands.
    The caller then sends ``state.controller.thrust`` and ``.R_d`` to the vehicles.
    Returns False on a non-finite command.
    """
    if k % clock.control_every == 0:
        if not control_period(t, k // clock.control_every, clock, plant, world, team, state):
            return False
    step_metrics(k, t, clock, team, state, log)
    thrust_commands(plant.vehicle, state.plant, state.controller, state.recorder.counters)
    return True


# --- Setup. -----------------------------------------------------------------------------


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
    vp = scenario.vehicle
    yaw = scenario.yaw
    heading = np.array(
        [[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0.0, 0.0, 1.0]]
    )
    R = np.tile(heading, (n, 1, 1))
    rotors = np.zeros((n, 4))
    thrust = np.zeros(n)
    if vp is not None:
        # Airborne vehicles start in hover, grounded ones at idle.
        hover = hover_rotor_speed(vp, scenario.gravity)
        grounded = scenario.initial_position[:, 2] <= 0.0
        rotors[:] = np.where(grounded, vp.rotor_speed_min, hover)[:, None]
        thrust[:] = np.where(grounded, vp.thrust_min, vp.mass * scenario.gravity)
    plant = PlantState(
        x=scenario.initial_position.copy(),
        v=scenario.initial_velocity.copy(),
        delta=delta,
        R=R,
        omega=np.zeros((n, 3)),
        rotors=rotors,
        rotor_cmd=rotors.copy(),
        attitude_error=np.zeros(3),
    )
    controller = ControllerState(
        eso=eso,
        vhat=scenario.fto_initial.copy(),
        u=np.zeros((n, 3)),
        u_nominal=np.zeros((n, 3)),
        R_d=R.copy(),
        thrust=thrust,
        report=make_report(n),
    )
    bus = Bus(*(np.zeros((n, 3)) for _ in range(3)), *(np.zeros((m, 3)) for _ in range(3)))
    return SimState(plant, controller, bus, make_recorder(n))


def copy_state(state: SimState) -> SimState:
    """A deep copy (for a dry run that compiles without touching the real state)."""

    def copy(part):
        return type(part)(*(copy(a) if isinstance(a, tuple) else a.copy() for a in part))

    return copy(state)


#: Sensing-list room per follower in teams too large for all pairs (an overflow is counted).
SENSING_ROOM = 128


def make_team(scenario) -> Team:
    """The controllers' fixed parts for a scenario. With an infinite sensing radius every
    follower may sense every other; with a finite one the candidates are those within it,
    from the grid (:mod:`safehull.sensing`) every control period."""
    design = scenario.controller
    n = scenario.n_followers
    grid = bool(np.isfinite(design.sensing_radius))
    if grid:
        room = n * min(max(n - 1, 0), SENSING_ROOM)
        sensed_ptr, sensed_index = np.zeros(n + 1, np.int64), np.zeros(max(room, 1), np.int64)
        max_sensed = max(n - 1, 0)  # one follower may see them all: its inbox has room
    else:
        sensed_ptr, sensed_index = all_others(n)
        max_sensed = int(np.diff(sensed_ptr).max(initial=0))
    max_neighbours = int(np.diff(design.neighbour_ptr).max(initial=0))
    max_leaders = int(np.diff(design.leader_ptr).max(initial=0))
    return Team(
        design, sensed_ptr, sensed_index, make_heard(max_neighbours, max_leaders, max_sensed),
        make_scratch(max_sensed + len(design.barriers)), grid, np.zeros((n, 3), np.int64),
        np.zeros(n, np.int64), np.zeros(n, np.int64), np.zeros(n, np.int64),
        np.zeros((n, 3)), np.zeros(3, np.int64),
        float(scenario.config.safety.sensing_max_speed_m_s or np.inf),
    )  # fmt: skip


def make_plant(scenario):
    """The plant's type and constants, chosen once."""
    gravity = np.array([0.0, 0.0, -scenario.gravity])
    drag = np.ascontiguousarray(scenario.drag)
    if scenario.plant == "rotorpy":
        return PeerVehicles(scenario.vehicle, scenario.yaw)
    if scenario.vehicle is not None:
        return RigidBody(gravity, drag, scenario.vehicle, scenario.attitude_every, scenario.yaw,
                         scenario.ground, make_rigid_scratch())  # fmt: skip
    if scenario.integrator == "rk4":
        return PointMassRK4(gravity, drag)
    return PointMassEuler(gravity, drag)


def make_world(scenario) -> World:
    d = scenario.disturbance
    oscillator = make_oscillator(d, 0.5 * scenario.dt)
    comms = make_comms(scenario.config.comms, scenario.n_followers, scenario.control_dt,
                       scenario.config.seed)  # fmt: skip
    return World(d.constant, d.amplitude, d.frequency, d.phase, scenario.fan, oscillator,
                 leader_table(scenario.maneuver), comms)  # fmt: skip


def make_clock(scenario) -> Clock:
    return Clock(int(scenario.steps), float(scenario.dt), int(scenario.control_every),
                 float(scenario.control_dt), int(scenario.log_every), 0)  # fmt: skip


class Setup(NamedTuple):
    """Everything a loop needs, built once from a scenario."""

    clock: Clock
    plant: tuple
    world: World
    team: Team
    state: SimState
    log: SimLog


def setup(scenario, log_rows: int | None = None) -> Setup:
    """The loop's parts; the log holds the whole run, or ``log_rows`` samples (a buffer)."""
    clock = make_clock(scenario)
    rows = log_samples(clock) if log_rows is None else log_rows
    return Setup(
        clock, make_plant(scenario), make_world(scenario), make_team(scenario),
        initial_state(scenario), empty_log(rows, scenario.n_followers),
    )  # fmt: skip


class EngineRun(NamedTuple):
    """What :func:`run_engine` returns."""

    log: SimLog | None  # the whole log; None when it was streamed to a sink
    state: SimState
    code: int
    steps_done: int
    wall_time_s: float
    compile_time_s: float
    samples: int  # log samples that hold data


def kept_samples(log: SimLog, k_reached: int, log_every: int) -> int:
    """Log samples that hold data when a run stops at step ``k_reached``."""
    return min(log.t.shape[0], (k_reached - 1) // log_every + 1 if k_reached > 0 else 0)


def log_samples(clock: Clock) -> int:
    """Samples of a whole run's log (step 0, every log_every steps, the last step's)."""
    return clock.steps // clock.log_every + 1


#: A streamed log's buffer holds about this many bytes (chunks of whole samples).
STREAM_BUFFER_BYTES = 64 * 2**20


def stream_buffer_samples(n_followers: int) -> int:
    """Samples per chunk of a streamed log: about STREAM_BUFFER_BYTES of buffer."""
    per_sample = n_followers * (6 * 3 + 9 + 1 + 3) * 8 + 1
    return max(1, STREAM_BUFFER_BYTES // per_sample)


def run_engine(
    scenario,
    chunks: int = 50,
    progress: Callable[[float], None] | None = None,
    on_compile: Callable[[], None] | None = None,
    sink: Callable[[SimLog, int], None] | None = None,
    buffer_samples: int | None = None,
) -> EngineRun:
    """Run a scenario through the compiled loop.

    Parameters
    ----------
    scenario : Scenario
    chunks : int
        The loop is called at least this many times (each a compiled range of steps), so
        that ``progress(fraction)`` can report; Python does no per-step work.
    on_compile : callable, optional
        Called before the first (compiling) call when no compiled code is cached.
    sink : callable(log, first_sample), optional
        Stream the log instead of holding it: the loop writes into a buffer of
        ``buffer_samples`` samples (default :func:`stream_buffer_samples`), and after each
        chunk ``sink`` receives the rows filled (a view, valid only during the call) and
        the index of their first sample. Memory then stays bounded by the buffer.

    Returns
    -------
    EngineRun (``log`` None when streamed)
    """
    from ._numba_cache import has_cached_engine

    if scenario.plant == "rotorpy":
        raise ValueError("a RotorPy scenario runs in lock-step: use safehull.peer.run_peer")
    total = int(scenario.steps) // int(scenario.log_every) + 1
    per = max(1, int(buffer_samples or stream_buffer_samples(scenario.n_followers)))
    clock, plant, world, team, state, log = setup(scenario, None if sink is None else
                                                  min(per, total))  # fmt: skip
    steps = clock.steps
    if sink is None:
        chunks = max(1, chunks, steps // 20000)  # Ctrl-C is seen between two chunks
        bounds = np.linspace(0, steps + 1, chunks + 1).round().astype(np.int64)
    else:
        # Chunks of whole buffers (a buffer's samples, or fewer steps for Ctrl-C and
        # progress), so that a chunk never writes past its buffer.
        span = per * clock.log_every
        step_chunk = max(1, min(span, -(-(steps + 1) // max(1, chunks)), 20000))
        edges = {0, steps + 1}
        edges.update(range(0, steps + 1, span))
        edges.update(range(0, steps + 1, step_chunk))
        bounds = np.array(sorted(edges), dtype=np.int64)
    if on_compile is not None and not has_cached_engine():
        on_compile()
    t0 = time.perf_counter()
    run_steps(0, 0, clock, plant, world, team, state, log)
    compile_time = time.perf_counter() - t0

    code, k_reached, wall, flushed = OK, 0, 0.0, 0
    try:
        for k0, k1 in zip(bounds[:-1], bounds[1:], strict=True):
            if k1 <= k0:
                continue
            base = 0 if sink is None else flushed
            t0 = time.perf_counter()
            code, k_reached = run_steps(int(k0), int(k1), clock._replace(log_base=base), plant,
                                        world, team, state, log)  # fmt: skip
            wall += time.perf_counter() - t0
            if sink is not None:
                done = min(total, (min(int(k_reached), steps + 1) - 1) // clock.log_every + 1)
                if code != OK or done - flushed == log.t.shape[0] or done == total:
                    flushed = _flush(sink, log, flushed, done)
            if progress is not None:
                progress(min(1.0, k1 / (steps + 1)))
            if code != OK:
                break
    except KeyboardInterrupt:
        # Raised between chunks (compiled code does not see signals): the chunk before
        # it finished, so the state and the log up to k_reached are consistent.
        code = INTERRUPTED
        if sink is not None:
            done = min(total, (k_reached - 1) // clock.log_every + 1 if k_reached > 0 else 0)
            flushed = _flush(sink, log, flushed, done)
    if sink is not None:
        return EngineRun(None, state, int(code), int(min(k_reached, steps)), wall,
                         compile_time, flushed)  # fmt: skip
    kept = kept_samples(log, k_reached, clock.log_every) if code != OK else total
    if code != OK:
        log = truncate_log(log, kept)
    return EngineRun(log, state, int(code), int(min(k_reached, steps)), wall, compile_time,
                     kept)  # fmt: skip


def _flush(sink, log: SimLog, flushed: int, done: int) -> int:
    """Hand the buffer's rows of samples flushed..done - 1 to the sink and clear it."""
    if done > flushed:
        sink(truncate_log(log, done - flushed), flushed)
        clear_log(log)
    return max(flushed, done)
