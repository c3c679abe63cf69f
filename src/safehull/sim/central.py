"""The simulator's driver for the centralized filter (control.central): per control period
the broadcast and the team's rows, every follower's own law (observers, nominal command,
its box), the team's QP in Python (control.team_qp), the commands committed, then the
plant steps of the period in the compiled loop (``Clock.external_control``).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numba as nb

from safehull.control.deadlock import watch_stall
from safehull.control.ecbf import ACCELERATION
from safehull.control.qp import RELAXED
from safehull.control.team import (
    follower_design,
    follower_tick,
    make_team_rows,
    record_outcome,
    team_rows,
)
from safehull.control.team_qp import TeamQP
from safehull.sim.assemble import copy_state, setup
from safehull.sim.counters import C_INFEASIBLE_PERIODS, INTERRUPTED, NONFINITE, OK
from safehull.sim.loop import broadcast, run_steps
from safehull.sim.plant_types import command_attitude
from safehull.sim.recorder import empty_log, record_tick, truncate_log
from safehull.sim.state import EngineRun, kept_samples

#: |y - y0| above this times (1 + |y0|) counts as a change of the nominal command (the
#: solver's accuracy, not the decentralized QP's exact 1e-9).
MODIFIED_TOL = 1e-7


@nb.njit(cache=True, forceinline=False)
def central_period(t, sample, clock, team, world, state, rows):
    """The first half of control sample ``sample`` at t: the broadcast, the team's rows
    (before the observers move), then each follower's law (control.team.follower_tick:
    its ESO and FTO advanced, its nominal command, provisionally held in the box) with its
    y0 into ``rows.nominal``."""
    ps, ctrl, bus, rec = state
    broadcast(t, sample, world, team, state)
    design = team.design
    team_rows(t, design, bus.x, bus.v, ctrl.eso, team.sensed_ptr, team.sensed_index,
              team.scratch, rows)  # fmt: skip
    # Never jammed here (the team's QP answers for the pair rows), but as a bool computed at
    # run time: a constant False would type as Literal[bool] and compile the whole law a
    # second time for that signature (~1 min) beside the one the station and tests share.
    jammed = sample < 0
    for i in range(bus.x.shape[0]):
        follower_tick(i, t, clock.control_dt, design, bus.x, bus.v, bus.vhat, bus.age,
                      bus.leader_p, bus.leader_q, team.sensed_ptr, team.sensed_index,
                      ctrl.eso[i], ctrl.vhat[i], ctrl.escape[i], jammed, ctrl.active_sets[i],
                      team.heard, team.scratch, ctrl.u[i], ctrl.u_nominal[i])  # fmt: skip
        for k in range(3):
            rows.nominal[i, k] = team.scratch.vec[3][k]


@nb.njit(cache=True, forceinline=False)
def central_commit(t, dt, plant, team, state, rows, y, status, slack, count):
    """The second half: the team's commands y (N, 3) applied; each follower's ESO moved
    by what the new command changes in its update (linear in the command: Gamma_w (u - u
    provisional), exact), its stall watched on the team's answer (control.deadlock), the
    outcomes counted and, for a plant with attitude, the map (3)-(4). Returns False on a
    non-finite command."""
    ctrl, bus, rec = state.controller, state.bus, state.recorder
    design = team.design
    shift = design.input_form == ACCELERATION
    for i in range(y.shape[0]):
        watch_stall(follower_design(design, i), ctrl.escape[i], bus.v[i], rows.nominal[i], y[i],
                    not shift, dt)  # fmt: skip
        gamma = design.eso_gamma[i]
        modified = False
        for k in range(3):
            u_new = y[i, k] - (design.gravity[k] if shift else 0.0)
            change = u_new - ctrl.u[i, k]
            for r in range(3):
                ctrl.eso[i, k, r] += gamma[k, r, 1] * change
            ctrl.u[i, k] = u_new
            if abs(y[i, k] - rows.nominal[i, k]) > MODIFIED_TOL * (1.0 + abs(rows.nominal[i, k])):
                modified = True
        record_outcome(ctrl.report, i, (status[i], modified, slack[i], count[i], False),
                       ctrl.u[i])  # fmt: skip
        # Each infeasible period counted (not explained: the event table explains a
        # follower's own rows, sim.infeasibility).
        relaxed = status[i] == RELAXED
        if relaxed and not rec.in_period[i]:
            rec.counters[C_INFEASIBLE_PERIODS] += 1
        rec.in_period[i] = relaxed
    finite = record_tick(t, design, ctrl.report, ctrl.u, rec)
    command_attitude(plant, ctrl, rec.counters)
    return finite


def run_central(scenario, progress: Callable[[float], None] | None = None,
                on_compile: Callable[[], None] | None = None,
                team_qp: TeamQP | None = None) -> EngineRun:  # fmt: skip
    """Run a scenario with ``safety.method = "centralized"``: as
    :func:`safehull.sim.drive.run_engine`, with the team's QP solved between the laws and
    the plant every control period (by ``team_qp``, a fresh :class:`TeamQP` for the
    scenario's team, when given: its solve times and counts are then the caller's to
    read)."""
    from safehull._numba_cache import first_compilation, has_cached_engine

    clock, plant, world, team, state, log = setup(scenario)
    n = scenario.n_followers
    rows = make_team_rows(n, team.sensed_index.shape[0], team.design.barriers.shape[0])
    qp = TeamQP(n)
    external = clock._replace(external_control=True)
    cached = has_cached_engine()
    if on_compile is not None and not cached:
        on_compile()
    t0 = time.perf_counter()
    with first_compilation("run_steps", cached):
        dry = copy_state(state)
        central_period(0.0, 0, clock, team, world, dry, rows)
        solution = qp.solve(rows)
        central_commit(0.0, clock.control_dt, plant, team, dry, rows, *solution)
        run_steps(0, 0, external, plant, world, team, state, empty_log(1, n))
    compile_time = time.perf_counter() - t0
    qp = team_qp if team_qp is not None else TeamQP(n)
    every, steps = clock.control_every, clock.steps
    code, k_reached = OK, 0
    report = max(1, (steps // every) // 50)
    t0 = time.perf_counter()
    try:
        for sample, k in enumerate(range(0, steps + 1, every)):
            t = k * clock.dt
            central_period(t, sample, clock, team, world, state, rows)
            if not central_commit(t, clock.control_dt, plant, team, state, rows,
                                  *qp.solve(rows)):  # fmt: skip
                code, k_reached = NONFINITE, k
                break
            code, k_reached = run_steps(k, min(k + every, steps + 1), external, plant, world,
                                        team, state, log)  # fmt: skip
            if code != OK:
                break
            if progress is not None and sample % report == 0:
                progress(min(1.0, (k + every) / (steps + 1)))
    except KeyboardInterrupt:
        code = INTERRUPTED
    wall = time.perf_counter() - t0
    kept = kept_samples(log, k_reached, clock.log_every) if code != OK else log.t.shape[0]
    if code != OK:
        log = truncate_log(log, kept)
    return EngineRun(log, state, int(code), int(min(k_reached, steps)), wall, compile_time,
                     kept)  # fmt: skip
