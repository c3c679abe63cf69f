"""One run on several cores: each control period's laws and each plant step shared by threads.

The run's threads (a *crew*) meet on a barrier (sim.barrier: spinning, sleeping only through
long waits). Each control period:
the calling thread posts the period (the leaders now); every thread puts its own block of
followers (contiguous, thread w the followers ``bounds[w]:bounds[w + 1]``) on the bus; the
calling thread refreshes the sensing lists; every thread runs its block's laws with its
own inbox, messages and scratch; after the barrier the calling thread keeps, in follower
order, what the one-thread loop keeps as it goes (the event table of infeasible periods,
the link counters, the outcome counts). Each plant step, for point-mass vehicles without
walls, obstacles or fan (else on the calling thread): every thread computes its block's
pair metrics and log rows, and once every block has read the positions, moves its
vehicles and checks them; the calling thread merges the blocks' closest pairs in block
order. A vehicle's rows are written and read by the thread that owns it (its bus rows,
its Verlet check, its finiteness check), so few of them cross between the cores.

Every follower's law reads the same broadcast and writes only its own rows, whichever
thread runs it, and what is kept in order is kept in the same order, so a run on any
number of threads equals the one-thread run bit for bit (tests/sim/test_crew.py).
"""

from __future__ import annotations

import threading
from typing import NamedTuple

import numba as nb
import numpy as np

from safehull.leaders import leaders_at
from safehull.neighbours import SKIN, moved_since_build, rebuild_candidates
from safehull.plant.disturbance import oscillator_advance_rows, oscillator_reset
from safehull.sim.barrier import barrier_wait, make_barrier_state
from safehull.sim.comms import measure_rows
from safehull.sim.counters import (
    C_MESSAGE_AGE_MAX,
    C_NONFINITE_T,
    C_STALE_LINK_READS,
    EVENT_WIDTH,
    NONFINITE,
    OK,
)
from safehull.sim.infeasibility import note_staged_outcome, stage_outcome
from safehull.sim.loop import (
    GO_ON,
    RESYNC_STEPS,
    finish_step,
    follower_period,
    note_sensing,
    resume_disturbance,
)
from safehull.sim.plant_types import (
    PEER_VEHICLES,
    POINT_MASS_EULER,
    POINT_MASS_RK4,
    advance_point_masses,
    command_attitude,
)
from safehull.sim.recorder import log_rows, merge_pair_parts, pair_metrics_rows, record_tick

#: What the calling thread posts in ``Crew.period[AT_PHASE]``: the laws of a control period,
#: the metrics and plant of a step, or leave.
LAWS, STEP, STOP = 1.0, 2.0, -1.0
#: The slots of ``Crew.period``: t, the control sample, the phase; whether the step is logged
#: and into which row of the log, whether the plant moves.
AT_T, AT_SAMPLE, AT_PHASE, AT_LOGGED, AT_ROW, AT_MOVES = range(6)
#: The columns of ``Crew.flags``: whether a block moved since the sensing lists were built;
#: the flat index (3 i + d) of its first non-finite state entry after the plant step, or -1.
F_MOVED, F_BAD = 0, 1


class Crew(NamedTuple):
    """The threads of one run and what each holds of its own."""

    threads: int
    barrier: np.ndarray  # sim.barrier's shared state
    senses: np.ndarray  # (T,) int64: each thread's barrier sense
    period: np.ndarray  # (6,): what the calling thread posts (slots AT_T ... AT_MOVES)
    bounds: np.ndarray  # (T + 1,) int64: thread w's followers bounds[w]:bounds[w + 1]
    counters: np.ndarray  # (T, counters): each thread's link counters of the period
    staged: np.ndarray  # (N, EVENT_WIDTH): conflicts of periods opened this period
    parts: np.ndarray  # (T, 3): each block's closest pair of the step (recorder)
    flags: np.ndarray  # (T, 2) int64: each block's F_MOVED and F_BAD
    steps_plant: bool  # the metrics and the plant on the threads too (point masses, no
    #                    walls, obstacles or fan); else on the calling thread


def _copied(part):
    """A thread's own copy of a (nested) tuple of arrays: the same types, new memory."""
    if isinstance(part, np.ndarray):
        return part.copy()
    if isinstance(part, tuple):
        items = [_copied(item) for item in part]
        return type(part)(*items) if hasattr(part, "_fields") else tuple(items)
    return part


def make_crew(plant, world, team, counters: int, threads: int) -> Crew:
    """A crew of ``threads`` threads for a run (every array's shape but none of its types
    depends on the threads: one compilation serves any number)."""
    n = team.design.alpha.shape[0]
    point_mass = plant.kind in (POINT_MASS_RK4, POINT_MASS_EULER)
    steps_plant = point_mass and not world.fan.enabled and team.design.barriers.shape[0] == 0
    return Crew(
        threads, make_barrier_state(), np.zeros(threads, dtype=np.int64), np.zeros(6),
        np.array([w * n // threads for w in range(threads + 1)], dtype=np.int64),
        np.zeros((threads, counters)), np.zeros((n, EVENT_WIDTH)), np.zeros((threads, 3)),
        np.zeros((threads, 2), dtype=np.int64), bool(steps_plant),
    )  # fmt: skip


def own_buffers(team, world) -> tuple:
    """A thread's own inbox, messages and scratch (copies of the team's: the same types):
    (comms, heard, scratch) for :func:`serve`."""
    inbox = ("inbox_x", "inbox_v", "inbox_vhat", "inbox_age")
    comms = world.comms._replace(**{f: getattr(world.comms, f).copy() for f in inbox})
    return comms, _copied(team.heard), _copied(team.scratch)


@nb.njit(cache=True, forceinline=False, _nrt=False, nogil=True)
def laws_block(w, t, sample, clock, team, state, crew, comms, heard, scratch):
    """Thread w's followers' laws for control sample ``sample`` at t with its own inbox
    (``comms``), messages, scratch and counters, each opening conflict staged for the
    calling thread."""
    rec = state.recorder
    safety = team.design.safety_enabled
    for i in range(crew.bounds[w], crew.bounds[w + 1]):
        outcome = follower_period(i, t, sample, clock, team, state, comms, heard, scratch,
                                  crew.counters[w])  # fmt: skip
        if safety:
            stage_outcome(i, outcome[0], outcome[3], scratch, team.sensed_ptr,
                          team.sensed_index, rec, crew.staged)  # fmt: skip


@nb.njit(cache=True, forceinline=False, _nrt=False, nogil=True)
def laws_phase(w, t, sample, clock, world, team, state, crew, comms, heard, scratch):
    """Thread w's part of control sample ``sample``: its block's broadcast (each thread
    writes the bus rows of its own vehicles, so no row crosses between cores), then, once
    every block is on the bus and the calling thread has refreshed the sensing lists, its
    followers' laws (:func:`laws_block`)."""
    ps, ctrl, bus, _ = state
    first, last = crew.bounds[w], crew.bounds[w + 1]
    measure_rows(world.comms, sample, ps.x, ps.v, ctrl.vhat, bus.x, bus.v, bus.vhat, first,
                 last)  # fmt: skip
    if team.grid and team.grid_state[0] == 1:
        skin = SKIN * team.design.sensing_radius
        moved = moved_since_build(bus.x, team.design.metric, skin, team.grid_anchor, first, last)
        crew.flags[w, F_MOVED] = 1 if moved else 0
    barrier_wait(crew.barrier, crew.threads, crew.senses, w)
    if team.grid:
        if w == 0:
            refresh_lists(team, state, crew)
        barrier_wait(crew.barrier, crew.threads, crew.senses, w)
    laws_block(w, t, sample, clock, team, state, crew, comms, heard, scratch)


@nb.njit(cache=True, inline="always")
def refresh_lists(team, state, crew):
    """sim.loop.broadcast's sensing lists from the blocks' moves (any block moved: rebuilt,
    as neighbours.refresh_candidates does), and what they could not hold (its counters)."""
    bus, rec = state.bus, state.recorder
    design = team.design
    moved = False
    for w in range(crew.threads):
        if crew.flags[w, F_MOVED] != 0:
            moved = True
    if team.grid_state[0] == 1 and not moved:
        needed = team.grid_state[1]
    else:
        radius = design.sensing_radius
        needed = rebuild_candidates(
            bus.x, design.metric, radius, SKIN * radius, team.grid_anchor, team.grid_state,
            team.sensed_ptr, team.sensed_index, team.grid_cells, team.grid_keys,
            team.grid_order, team.grid_sorted,
        )  # fmt: skip
    note_sensing(needed, team, bus, rec.counters)


@nb.njit(cache=True, forceinline=False, _nrt=False, nogil=True)
def step_block(w, dt, plant, world, team, state, log, crew):
    """Thread w's followers' part of the posted plant step: the pair metrics (its block's
    closest pair into ``crew.parts[w]``), its rows of the log, and once every block has
    read the positions, the disturbance and the plant of its vehicles."""
    ps, ctrl, _, rec = state
    first, last = crew.bounds[w], crew.bounds[w + 1]
    design = team.design
    logged, row = crew.period[AT_LOGGED] > 0.0, np.int64(crew.period[AT_ROW])
    pair_metrics_rows(first, last, ps.x, design.metric, design.safe_distance, rec, log,
                      logged, row, team.sensed_ptr, team.sensed_index, team.grid,
                      crew.parts[w])  # fmt: skip
    if logged:
        log_rows(row, ps, ctrl, log, first, last)
    if crew.period[AT_MOVES] > 0.0:
        barrier_wait(crew.barrier, crew.threads, crew.senses, w)
        osc = world.oscillator
        oscillator_advance_rows(world.constant, world.amplitude, osc, ps.delta[1], first, last)
        oscillator_advance_rows(world.constant, world.amplitude, osc, ps.delta[2], first, last)
        advance_point_masses(plant, dt, ps, ctrl, first, last)
        bad = -1
        for i in range(first, last):
            for d in range(3):
                if bad < 0 and not (np.isfinite(ps.x[i, d]) and np.isfinite(ps.v[i, d])):
                    bad = 3 * i + d
        crew.flags[w, F_BAD] = bad
        barrier_wait(crew.barrier, crew.threads, crew.senses, w)
        # As finish_step: Delta at t + dt becomes Delta at t of the next step, entry by
        # entry in order up to the first non-finite one (the blocks before it in full).
        stop = 3 * ps.x.shape[0]
        for u in range(crew.threads):
            if crew.flags[u, F_BAD] >= 0:
                stop = crew.flags[u, F_BAD] + 1
                break
        for flat in range(3 * first, min(3 * last, stop)):
            ps.delta[0, flat // 3, flat % 3] = ps.delta[2, flat // 3, flat % 3]


@nb.njit(cache=True, forceinline=False, _nrt=False, nogil=True)
def serve(w, clock, plant, world, team, state, log, crew, comms, heard, scratch):
    """Thread w (w >= 1) of the crew, with its own buffers (:func:`own_buffers`): its
    block's part of each posted phase, until the calling thread posts STOP."""
    while True:
        barrier_wait(crew.barrier, crew.threads, crew.senses, w)
        phase = crew.period[AT_PHASE]
        if phase == STOP:
            return
        if phase == LAWS:
            sample = np.int64(crew.period[AT_SAMPLE])
            laws_phase(w, crew.period[AT_T], sample, clock, world, team, state, crew, comms,
                       heard, scratch)  # fmt: skip
        else:
            step_block(w, clock.dt, plant, world, team, state, log, crew)
        barrier_wait(crew.barrier, crew.threads, crew.senses, w)


@nb.njit(cache=True, forceinline=False, _nrt=False, nogil=True)
def release(crew):
    """The calling thread lets the crew's other threads go (they leave :func:`serve`)."""
    crew.period[AT_PHASE] = STOP
    barrier_wait(crew.barrier, crew.threads, crew.senses, 0)


@nb.njit(cache=True, inline="always")
def crewed_control_period(t, sample, clock, plant, world, team, state, crew):
    """sim.loop.control_period with the laws shared by the crew (the calling thread's
    part); the same result, kept in the same order."""
    ps, ctrl, bus, rec = state
    leaders_at(world.leaders, t, bus.leader_p, bus.leader_q, bus.leader_r)
    crew.period[AT_T], crew.period[AT_SAMPLE], crew.period[AT_PHASE] = t, sample, LAWS
    barrier_wait(crew.barrier, crew.threads, crew.senses, 0)
    # Thread 0 as an int64 computed at run time: a constant 0 would type as Literal[int]
    # and compile the phase a second time for this call beside the other threads' one.
    laws_phase(np.int64(0), t, sample, clock, world, team, state, crew, world.comms,
               team.heard, team.scratch)  # fmt: skip
    barrier_wait(crew.barrier, crew.threads, crew.senses, 0)
    c = rec.counters
    for w in range(crew.threads):  # what deliver counts: reads of stale links, the oldest
        c[C_STALE_LINK_READS] += crew.counters[w, C_STALE_LINK_READS]
        c[C_MESSAGE_AGE_MAX] = max(c[C_MESSAGE_AGE_MAX], crew.counters[w, C_MESSAGE_AGE_MAX])
        crew.counters[w, C_STALE_LINK_READS] = 0.0
    design = team.design
    if design.safety_enabled:
        report = ctrl.report
        for i in range(bus.x.shape[0]):
            note_staged_outcome(t, i, report.status[i], report.slack[i], rec, crew.staged)
    finite = record_tick(t, design, ctrl.report, ctrl.u, rec)
    command_attitude(plant, ctrl, rec.counters)
    return finite


@nb.njit(cache=True, inline="always")
def crewed_finish_step(k, k_end, t, clock, plant, world, team, state, log, crew):
    """sim.loop.finish_step with the metrics and the plant on the crew where it steps the
    plant (``crew.steps_plant``): the same results, the same returns."""
    if not crew.steps_plant:
        return finish_step(k, k_end, t, clock, plant, world, team, state, log)
    rec = state.recorder
    period = crew.period
    logged = k % clock.log_every == 0
    row = k // clock.log_every - clock.log_base
    moves = k < clock.steps
    period[AT_T], period[AT_PHASE] = t, STEP
    period[AT_LOGGED], period[AT_ROW] = 1.0 if logged else 0.0, row
    period[AT_MOVES] = 1.0 if moves else 0.0
    barrier_wait(crew.barrier, crew.threads, crew.senses, 0)
    if logged:
        log.t[row] = t
    step_block(np.int64(0), clock.dt, plant, world, team, state, log, crew)
    barrier_wait(crew.barrier, crew.threads, crew.senses, 0)
    merge_pair_parts(t, crew.parts, team.design.safe_distance, rec)
    if not moves:
        return OK, k_end
    world.oscillator.at_step[0] = k + 1
    for w in range(crew.threads):  # the blocks checked their vehicles (step_block)
        if crew.flags[w, F_BAD] >= 0:
            rec.counters[C_NONFINITE_T] = t + clock.dt
            return NONFINITE, k + 1
    return GO_ON, k


@nb.njit(cache=True, forceinline=False, _nrt=False, nogil=True)
def run_steps_crewed(k_start, k_end, clock, plant, world, team, state, log, crew):
    """sim.loop.run_steps on the calling thread of a crew whose other threads are in
    :func:`serve`: the same steps, the same result."""
    dt = clock.dt
    peer = plant.kind == PEER_VEHICLES
    resume_disturbance(k_start, dt, plant, world, state.plant)
    for k in range(k_start, k_end):
        t = k * dt
        if not peer and k % RESYNC_STEPS == 0:
            oscillator_reset(world.frequency, world.phase, world.oscillator, t)
        if k % clock.control_every == 0 and not clock.external_control:
            sample = k // clock.control_every
            if not crewed_control_period(t, sample, clock, plant, world, team, state, crew):
                return NONFINITE, k
        code, reached = crewed_finish_step(k, k_end, t, clock, plant, world, team, state, log,
                                           crew)  # fmt: skip
        if code != GO_ON:
            return code, reached
    return OK, k_end


class CrewThreads:
    """The crew's other threads, started and let go around a run (a context manager):
    ``with CrewThreads(crew, clock, plant, world, team, state, log): run_steps_crewed(...)``.
    """

    def __init__(self, crew: Crew, clock, plant, world, team, state, log):
        self.crew = crew
        self.args = (clock, plant, world, team, state, log, crew)
        self.buffers = [own_buffers(team, world) for _ in range(1, crew.threads)]
        self.threads: list[threading.Thread] = []

    def __enter__(self) -> Crew:
        for w, buffers in enumerate(self.buffers, start=1):
            thread = threading.Thread(target=serve, args=(w, *self.args, *buffers), daemon=True,
                                      name=f"safehull-crew-{w}")  # fmt: skip
            thread.start()
            self.threads.append(thread)
        return self.crew

    def __exit__(self, *exc) -> None:
        release(self.crew)
        for thread in self.threads:
            thread.join()


def compile_crew(clock, plant, world, team, state, log, crew: Crew) -> None:
    """Compile (or load) the crew's functions for these arguments without running a step:
    the threads then start on compiled code."""
    run_steps_crewed(0, 0, clock, plant, world, team, state, log, crew)
    args = (1, clock, plant, world, team, state, log, crew, world.comms, team.heard, team.scratch)
    serve.compile(tuple(nb.typeof(a) for a in args))
    release.compile((nb.typeof(crew),))
