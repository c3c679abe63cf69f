"""RotorPy as the plant: the compiled controller in lock-step with a peer simulator.

Each plant step the vehicles' states go into the controller's state, :func:`peer_step`
(the same compiled control period, metrics and log as the simulator's loop) computes the
commands, and the peer advances. The loop is Python, as fast as RotorPy.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from safehull.plant.disturbance import total_disturbance
from safehull.sim.assemble import copy_state, setup
from safehull.sim.counters import C_MIN_BODY_Z, C_NONFINITE_T, INTERRUPTED, NONFINITE, OK
from safehull.sim.loop import peer_step
from safehull.sim.recorder import empty_log, truncate_log
from safehull.sim.state import EngineRun, kept_samples


def run_peer(
    scenario,
    progress: Callable[[float], None] | None = None,
    on_compile: Callable[[], None] | None = None,
) -> EngineRun:
    """Run a scenario on RotorPy, one ``Multirotor`` per follower, in lock-step.

    Each plant step: the vehicles' positions, velocities and attitudes go into the
    controller's state, :func:`peer_step` (the same compiled control period, metrics and
    log as the simulator's loop) computes the commands, and RotorPy advances with the
    thrust and R_d (``cmd_ctatt``) and, as an external force, the scenario's drag rho v and
    disturbance Delta(t). The loop is Python, as fast as RotorPy.
    """
    from safehull._numba_cache import first_compilation, has_cached_engine
    from safehull.plant.rotorpy_plant import RotorPyFleet, rotorpy_parameter_set, rotorpy_wind

    rc = scenario.rotorpy
    n = scenario.n_followers
    le = scenario.log_every
    clock, plant, world, team, state, log = setup(scenario)
    wind = rotorpy_wind(rc.wind_kind, rc.wind_args, n) if rc.wind_kind is not None else None
    quad = rotorpy_parameter_set(rc.parameter_set, rc.overrides)
    fleet = RotorPyFleet(quad, scenario.initial_position, aero=rc.aero, wind=wind)
    for s, v0 in zip(fleet.states, scenario.initial_velocity, strict=True):
        s["v"] = v0.copy()

    cached = has_cached_engine()
    if on_compile is not None and not cached:
        on_compile()
    t0 = time.perf_counter()
    dry_clock = clock._replace(log_every=1 << 62)
    with first_compilation("run_steps", cached):
        peer_step(0, dry_clock, plant, world, team, copy_state(state), empty_log(1, n))
    compile_time = time.perf_counter() - t0

    code, k_done = OK, clock.steps
    t0 = time.perf_counter()
    try:
        _peer_loop(scenario, fleet, (clock, plant, world, team, state, log), progress)
    except _PeerStop as stop:
        code, k_done = stop.code, stop.k_done
    wall = time.perf_counter() - t0
    if code != OK:
        log = truncate_log(log, kept_samples(log, k_done + 1 if k_done > 0 else 0, le))
    return EngineRun(log, state, int(code), int(k_done), wall, compile_time, log.t.shape[0])


class _PeerStop(Exception):  # noqa: N818 - a control-flow signal, not an error
    def __init__(self, code: int, k_done: int):
        self.code, self.k_done = code, k_done


def _peer_loop(scenario, fleet, loop_args, progress):
    """The lock-step loop of :func:`run_peer`; raises _PeerStop unless every step ran."""
    state = loop_args[4]
    ps, ctrl = state.plant, state.controller
    steps, dt = scenario.steps, scenario.dt
    vp = scenario.vehicle
    c = state.recorder.counters
    report = max(1, steps // 50)
    k_done = 0
    try:
        for k in range(steps + 1):
            t = k * dt
            ps.x[:] = fleet.positions()
            ps.v[:] = fleet.velocities()
            ps.R[:] = fleet.attitudes()
            if not (np.all(np.isfinite(ps.x)) and np.all(np.isfinite(ps.v))):
                c[C_NONFINITE_T] = t
                raise _PeerStop(NONFINITE, k_done)
            c[C_MIN_BODY_Z] = min(c[C_MIN_BODY_Z], float(ps.R[:, 2, 2].min()))
            if not peer_step(k, *loop_args):
                raise _PeerStop(NONFINITE, k_done)
            k_done = k
            if k == steps:
                break
            x_now = ps.x[None]
            delta = total_disturbance(scenario.disturbance, scenario.fan, np.array([t]), x_now)
            fleet.step(ctrl.thrust, ctrl.R_d, dt, vp.mass * (scenario.drag * ps.v + delta[0]))
            if progress is not None and k % report == 0:
                progress(k / steps)
    except KeyboardInterrupt:
        raise _PeerStop(INTERRUPTED, k_done) from None
