"""The compiled lock-step loop (Sec. 4): control periods, per-step metrics, the disturbance and
the plant, one numba function over a range of steps."""

from __future__ import annotations

import numba as nb
import numpy as np

from safehull.control.follower import follower_law
from safehull.control.qp import RELAXED
from safehull.control.team import follower_design, hear, record_outcome
from safehull.leaders import leaders_at
from safehull.neighbours import SKIN, fastest_speed, refresh_candidates
from safehull.plant.disturbance import (
    fan_gust,
    fan_profile,
    oscillator_advance,
    oscillator_reset,
)
from safehull.sim.comms import deliver, measure
from safehull.sim.counters import (
    C_NONFINITE_T,
    C_SENSING_OVERFLOW,
    C_SENSING_SPEED,
    NONFINITE,
    OK,
)
from safehull.sim.infeasibility import note_outcome
from safehull.sim.plant_types import (
    PEER_VEHICLES,
    advance_plant,
    command_attitude,
)
from safehull.sim.recorder import (
    barrier_metrics,
    log_sample,
    pair_metrics,
    record_tick,
)


@nb.njit(cache=True, inline="always")
def broadcast(t, sample, world, team, state):
    """The start of control sample ``sample`` at time t: the leaders now, the broadcast (the
    measured state, :func:`safehull.sim.comms.measure`) and, with a sensing radius, the
    sensing lists (who is within the radius now: a superset, Verlet lists)."""
    ps, ctrl, bus, rec = state
    leaders_at(world.leaders, t, bus.leader_p, bus.leader_q, bus.leader_r)
    measure(world.comms, sample, ps.x, ps.v, ctrl.vhat, bus.x, bus.v, bus.vhat)
    if team.grid:
        radius = team.design.sensing_radius
        needed = refresh_candidates(
            bus.x, team.design.metric, radius, SKIN * radius, team.grid_anchor,
            team.grid_state, team.sensed_ptr, team.sensed_index, team.grid_cells,
            team.grid_keys, team.grid_order, team.grid_sorted,
        )  # fmt: skip
        note_sensing(needed, team, bus, rec.counters)


@nb.njit(cache=True, inline="always")
def note_sensing(needed, team, bus, counters):
    """What the sensing lists could not hold this period: more candidate pairs (``needed``)
    than their capacity, a follower faster than the speed bound the skin assumes."""
    if needed > team.sensed_index.shape[0]:
        counters[C_SENSING_OVERFLOW] += 1
    # (with no speed bound nothing can exceed it: the scan is skipped)
    if team.max_speed < np.inf and fastest_speed(bus.v) > team.max_speed:
        counters[C_SENSING_SPEED] += 1


@nb.njit(cache=True, inline="always")
def follower_period(i, t, sample, clock, team, state, comms, heard, scratch, counters):
    """Follower i's part of control sample ``sample``: what it holds of the others
    (:func:`safehull.sim.comms.deliver` into ``comms``' inbox; the bus itself with ideal
    links), its messages (``heard``) and its law (in ``scratch``), the outcome into the
    team's report. ``comms``, ``heard``, ``scratch`` and ``counters`` are the thread's own
    where several threads share the period (sim.crew). Returns follower_law's outcome."""
    _, ctrl, bus, _ = state
    design = team.design
    if comms.active:
        deliver(comms, sample, i, design, team.sensed_ptr, team.sensed_index, bus.x, bus.v,
                bus.vhat, counters)  # fmt: skip
        heard_x, heard_v, heard_vhat = comms.inbox_x, comms.inbox_v, comms.inbox_vhat
        heard_age = comms.inbox_age
    else:
        heard_x, heard_v, heard_vhat, heard_age = bus.x, bus.v, bus.vhat, bus.age
    # control.team.follower_tick's two steps, inlined: its messages, then the law.
    hear(i, design, heard_x, heard_v, heard_vhat, heard_age, bus.leader_p, bus.leader_q,
         team.sensed_ptr, team.sensed_index, heard)  # fmt: skip
    outcome = follower_law(
        t, clock.control_dt, follower_design(design, i), heard_x[i], heard_v[i], heard,
        ctrl.eso[i], ctrl.vhat[i], ctrl.escape[i], ctrl.report.status[i] == RELAXED,
        ctrl.active_sets[i], scratch, ctrl.u[i], ctrl.u_nominal[i],
    )  # fmt: skip
    record_outcome(ctrl.report, i, outcome, ctrl.u[i])
    return outcome


@nb.njit(cache=True, inline="always")
def control_period(t, sample, clock, plant, world, team, state):
    """Control sample ``sample`` at time t: the leaders now, the broadcast (the measured
    state, :func:`safehull.sim.comms.measure`), the sensing lists, every follower's law on
    what it holds of the others (:func:`safehull.sim.comms.deliver`; the bus itself with ideal
    links), the outcomes counted, and (for a plant with attitude) the attitude map
    (3)-(4). Returns False on a non-finite command.

    Inlined into the loop. Compiled on its own, its call would pass every array of the
    team's design, inbox, scratch and state (about 90) on each period: measured, that
    call made paper-ecbf 1.6x slower (187 against 117 ms) than inlining, which costs
    ~15 s more compilation.
    """
    ps, ctrl, bus, rec = state
    broadcast(t, sample, world, team, state)
    design = team.design
    for i in range(bus.x.shape[0]):
        outcome = follower_period(i, t, sample, clock, team, state, world.comms, team.heard,
                                  team.scratch, rec.counters)  # fmt: skip
        if design.safety_enabled:  # while follower i's rows are in the scratch
            note_outcome(t, i, outcome[0], outcome[2], outcome[3], team.scratch,
                         team.sensed_ptr, team.sensed_index, rec)  # fmt: skip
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


#: finish_step's code for "the loop goes on".
GO_ON = -1


@nb.njit(cache=True, inline="always")
def resume_disturbance(k_start, dt, plant, world, ps):
    """The disturbance's phasors brought to step k_start (the loop's first step).

    They are re-anchored to exact values every RESYNC_STEPS steps, wherever the chunks
    start, so the run does not depend on how it was cut into chunks (a streamed log's
    chunks equal one call's). A chunk that resumes where the last one stopped goes on from
    the phasors as they are; any other start is brought there from the last anchor (2 half
    steps a step: O(N RESYNC_STEPS), once). A peer applies its own disturbance."""
    osc = world.oscillator
    if plant.kind != PEER_VEHICLES and osc.at_step[0] != k_start:
        anchor = k_start - k_start % RESYNC_STEPS
        oscillator_reset(world.frequency, world.phase, osc, anchor * dt)
        for _ in range(2 * (k_start - anchor)):
            oscillator_advance(world.constant, world.amplitude, osc, ps.delta[1])
        osc.at_step[0] = k_start


@nb.njit(cache=True, forceinline=True, _nrt=False)
def finish_step(k, k_end, t, clock, plant, world, team, state, log):
    """Plant step k after its control period: the metrics and the log, the disturbance,
    the plant. Returns (GO_ON, k), or what the loop returns: (OK, k_end) past the run's
    last step, (NONFINITE, k + 1) where the state stopped being finite.

    Compiled once and inlined by LLVM (``forceinline``) into this loop and the threads'
    (sim.crew): one compilation of the metrics and plants for both (decision 38)."""
    ps = state.plant
    c = state.recorder.counters
    dt = clock.dt
    step_metrics(k, t, clock, team, state, log)
    if plant.kind == PEER_VEHICLES:
        advance_plant(plant, k, dt, ps, state.controller, c)
        return GO_ON, k
    if k >= clock.steps:
        return OK, k_end
    advance_disturbance(t, dt, world, ps)
    world.oscillator.at_step[0] = k + 1
    advance_plant(plant, k, dt, ps, state.controller, c)
    for i in range(ps.x.shape[0]):
        for d in range(3):
            ps.delta[0, i, d] = ps.delta[2, i, d]
            if not (np.isfinite(ps.x[i, d]) and np.isfinite(ps.v[i, d])):
                c[C_NONFINITE_T] = t + dt
                return NONFINITE, k + 1
    return GO_ON, k


@nb.njit(cache=True, forceinline=False, _nrt=False, nogil=True)
def run_steps(k_start, k_end, clock, plant, world, team, state, log):
    """Run plant steps k_start <= k < k_end (k = steps logs the final state only).

    Compiled without numba's reference counting (``_nrt=False``): nothing in the loop
    allocates, and the atomic refcount traffic on the arrays of the parameter tuples
    would otherwise cost more than the whole control law. Compiled once, for every plant
    (:class:`safehull.sim.plant_types.Plant`). It releases the GIL (``nogil``): runs in
    threads of one process proceed in parallel.

    For vehicles stepped by a peer (``PEER_VEHICLES``), the caller writes the measured
    x, v and R into ``state.plant`` before each step and the step ends with the thrust
    commands (``state.controller.thrust`` and ``.R_d`` go to the peer): see
    :func:`peer_step`.

    Returns
    -------
    code : OK, or NONFINITE if a state or command stopped being finite
    k : the step reached
    """
    dt = clock.dt
    peer = plant.kind == PEER_VEHICLES  # the peer applies its own disturbance
    resume_disturbance(k_start, dt, plant, world, state.plant)
    for k in range(k_start, k_end):
        t = k * dt
        if not peer and k % RESYNC_STEPS == 0:
            oscillator_reset(world.frequency, world.phase, world.oscillator, t)
        if k % clock.control_every == 0 and not clock.external_control:
            if not control_period(t, k // clock.control_every, clock, plant, world, team, state):
                return NONFINITE, k
        code, reached = finish_step(k, k_end, t, clock, plant, world, team, state, log)
        if code != GO_ON:
            return code, reached
    return OK, k_end


def peer_step(k, clock, plant, world, team, state, log) -> bool:
    """For a plant stepped outside (a peer simulator): the controller's part of step k.

    The caller has written the measured x, v and attitude R into ``state.plant``; this
    runs the control period when due, the metrics and the log, and the thrust commands
    (one step of the compiled :func:`run_steps`, t = k dt). The caller then sends
    ``state.controller.thrust`` and ``.R_d`` to the vehicles. Returns False on a
    non-finite command.
    """
    code, _ = run_steps(k, k + 1, clock, plant, world, team, state, log)
    return code == OK
