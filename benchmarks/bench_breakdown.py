"""Where the compiled loop's time goes: ns per agent-step of each stage, against the whole loop.

Run:  python benchmarks/bench_breakdown.py  [--scenarios paper-ecbf swarm-100 swarm-1000]
                                             [--repeats 7]

For each scenario the engine is run to mid-horizon (a realistic state: neighbours near,
the filter active), then each stage of the loop is timed on that state in its own compiled
loop (the loop's own functions, called as the loop calls them):

- per control period, for every follower: ``broadcast`` (the leaders, the measured state,
  the sensing grid: the neighbour search), then the follower's tick as nested prefixes:
  its messages (``hear``), + the FTO ((24): synchronization error and rate), + the nominal
  command (41), + the ECBF rows (48)-(58), + the QP (62), + the ESO update (17); each
  stage's cost is its prefix's time less the previous prefix's;
- per plant step: the recorder (margins, collisions, the log sample), the disturbance, the
  plant step (RK4 of (1)-(2), or the rigid body).

Costs are medians of ``--repeats``, in ns per agent-step (an agent-step: one follower, one
plant step; a control-period stage is divided by the plant steps per period). Beside them,
in the same run: the whole loop's own ns per agent-step (``run_steps`` over the same
span) and what the stages leave of it (the loop's bookkeeping: each outcome recorded, the
infeasible periods noted, the deadlock watch, the non-finite checks, the per-follower
delivery), and this machine's measured throughput
(fused multiply-adds per ns, bytes copied per ns), so a stage's ns can be read against what
the machine does in that time. The per-stage floor (each stage's flops and bytes at that
throughput) is not computed here yet.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numba as nb
import numpy as np

import safehull
from safehull.control.ecbf import ESTIMATE, barrier, ecbf_row
from safehull.control.eso import eso_update
from safehull.control.fto import fto_rate, synchronization_error
from safehull.control.messages import LEADERS, NEIGHBOURS, SENSED
from safehull.control.nominal import nominal_command
from safehull.control.qp import solve_safety_qp
from safehull.control.rows import append_pair_row
from safehull.control.team import follower_design, hear
from safehull.sim.assemble import setup
from safehull.sim.loop import advance_disturbance, broadcast, run_steps, step_metrics
from safehull.sim.plant_types import advance_plant

STAGES = ("messages", "FTO (24)", "nominal (41)", "ECBF rows", "QP (62)", "ESO (17)")


@nb.njit(cache=True, _nrt=False)
def time_broadcast(reps, t, sample, world, team, state):
    for r in range(reps):
        broadcast(t, sample + r, world, team, state)


@nb.njit(cache=True, _nrt=False)
def time_follower_prefix(reps, depth, t, dt, team, state, eso_work, active_work):
    """The first ``depth`` stages of every follower's tick (STAGES' order), ``reps`` times,
    on the bus as it is (ideal links); the observers' states are not advanced (the ESO is
    updated on a copy, ``eso_work``, refreshed from the state each time; the QP's memory
    likewise, ``active_work``)."""
    ps, ctrl, bus, rec = state
    design = team.design
    h = team.heard
    scratch = team.scratch
    e, rate, delta_hat = scratch.vec[0], scratch.vec[1], scratch.vec[2]
    y0, y, lo, hi = scratch.vec[3], scratch.vec[4], scratch.vec[5], scratch.vec[6]
    w = scratch.vec[7]
    acc = 0.0
    for _ in range(reps):
        for i in range(bus.x.shape[0]):
            hear(i, design, bus.x, bus.v, bus.vhat, bus.age, bus.leader_p, bus.leader_q,
                 team.sensed_ptr, team.sensed_index, h)  # fmt: skip
            if depth < 2:
                acc += h.counts[SENSED]
                continue
            d = follower_design(design, i)
            x, v = bus.x[i], bus.v[i]
            nn, nl = h.counts[NEIGHBOURS], h.counts[LEADERS]
            for k in range(3):
                delta_hat[k] = ctrl.eso[i][k, 2]
            synchronization_error(ctrl.vhat[i], h.neighbour_vhat, h.neighbour_weight, nn,
                                  h.leader_q, h.leader_weight, nl, e)  # fmt: skip
            fto_rate(e, d.degree, d.fto_k1, d.fto_k2, d.fto_exponent, d.fto_mode,
                     d.fto_boundary, dt, rate)  # fmt: skip
            if depth < 3:
                acc += rate[0]
                continue
            un = ctrl.u_nominal[i]
            nominal_command(x, v, h.neighbour_x, h.neighbour_v, h.neighbour_weight, nn,
                            h.leader_p, h.leader_q, h.leader_weight, nl, ctrl.vhat[i], rate,
                            delta_hat, d.drag, d.gravity, d.k3, d.k4, un)  # fmt: skip
            if depth < 4:
                acc += ctrl.u_nominal[i][0]
                continue
            m = 0
            radius2 = d.sensing_radius * d.sensing_radius
            # The margin as the law takes it (its estimate after the ESO's T_1, erratum 6),
            # so that the rows, and the QP's remembered sets, are the loop's own.
            use_estimate = d.margin_mode == ESTIMATE and t >= d.eso_settle_time
            term = d.eso_error_bound if use_estimate else d.disturbance_bound
            own_hat = delta_hat if use_estimate else scratch.zeros
            for j in range(h.counts[SENSED]):
                if barrier(x, h.sensed_x[j], d.metric, 0.0) > radius2:
                    continue
                share = d.alpha / (d.alpha + h.sensed_alpha[j])
                ecbf_row(x, v, h.sensed_x[j], h.sensed_v[j], d.drag, h.sensed_drag[j],
                         d.metric, d.safe_distance, d.gain_h, d.gain_hdot, share, term,
                         own_hat, scratch.rows[m])  # fmt: skip
                m = append_pair_row(scratch, m, j, 1.0, 0.0)
            if depth < 5:
                acc += m
                continue
            for k in range(3):
                y0[k] = ctrl.u_nominal[i][k] + d.gravity[k]
                lo[k] = -d.alpha
                hi[k] = d.alpha
            for c in range(active_work.shape[1]):  # the last period's set, as in the loop
                active_work[i, c] = ctrl.active_sets[i, c]
            solve_safety_qp(scratch.normals, scratch.rhs, m, lo, hi, y0, y, scratch.qp, False,
                            active_work[i])  # fmt: skip
            if depth < 6:
                acc += y[0]
                continue
            for k in range(3):
                w[k] = y[k] + d.drag[k] * v[k]
                for c in range(3):
                    eso_work[i, k, c] = ctrl.eso[i][k, c]
            eso_update(eso_work[i], d.eso_phi, d.eso_gamma, x, w)
            acc += eso_work[i, 0, 0]
    return acc


@nb.njit(cache=True, _nrt=False)
def time_recorder(reps, k0, clock, team, state, log):
    for r in range(reps):
        k = k0 + r
        step_metrics(k, k * clock.dt, clock, team, state, log)


@nb.njit(cache=True, _nrt=False)
def time_disturbance(reps, k0, dt, world, ps):
    for r in range(reps):
        advance_disturbance((k0 + r) * dt, dt, world, ps)


@nb.njit(cache=True, _nrt=False)
def time_plant(reps, k0, dt, plant, ps, ctrl, counters):
    for r in range(reps):
        advance_plant(plant, k0 + r, dt, ps, ctrl, counters)


@nb.njit(cache=True, _nrt=False)
def fma_loop(n, a, b):
    s0 = s1 = s2 = s3 = 0.0
    for _ in range(n):
        s0 = s0 * a + b
        s1 = s1 * a + b
        s2 = s2 * a + b
        s3 = s3 * a + b
    return s0 + s1 + s2 + s3


def median_time(call, repeats: int) -> float:
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        call()
        out.append(time.perf_counter() - t0)
    return statistics.median(out)


def machine(repeats: int) -> tuple[float, float]:
    """(multiply-adds per ns, on four independent chains; bytes copied per ns, 64 MB)."""
    n = 20_000_000
    fma_loop(10, 0.5, 1.0)
    flops = 4 * n / (median_time(lambda: fma_loop(n, 0.999999, 1e-9), repeats) * 1e9)
    src, dst = np.ones(8 * 2**20), np.empty(8 * 2**20)
    copied = 2 * src.nbytes / (median_time(lambda: np.copyto(dst, src), repeats) * 1e9)
    return flops, copied


def breakdown(name: str, repeats: int) -> dict:
    scenario = safehull.load_scenario(name)
    clock, plant, world, team, state, log = setup(scenario)
    n = scenario.n_followers
    mid = (clock.steps // 2) // clock.control_every * clock.control_every
    run_steps(0, mid, clock, plant, world, team, state, log)  # the state at mid-horizon
    t, sample, dt = mid * clock.dt, mid // clock.control_every, clock.control_dt
    periods = max(1, int(2e6 // (n * 50)))  # ~0.1-1 s a measurement
    steps = periods * clock.control_every
    per_step = 1e9 / (n * steps)  # s of `periods` periods -> ns per agent-step
    ps = state.plant

    time_broadcast(1, t, sample, world, team, state)
    out = {"broadcast + neighbour search":
           median_time(lambda: time_broadcast(periods, t, sample, world, team, state),
                       repeats) * per_step}  # fmt: skip
    previous = 0.0
    eso_work = np.zeros((n, 3, 3))
    active_work = state.controller.active_sets.copy()
    for depth in range(1, len(STAGES) + 1):
        time_follower_prefix(1, depth, t, dt, team, state, eso_work, active_work)
        total = (
            median_time(
                lambda d=depth: time_follower_prefix(
                    periods, d, t, dt, team, state, eso_work, active_work
                ),
                repeats,
            )
            * per_step
        )
        out[STAGES[depth - 1]] = total - previous
        previous = total
    time_recorder(1, mid, clock, team, state, log)
    out["recorder"] = median_time(lambda: time_recorder(steps, mid, clock, team, state, log),
                                  repeats) * per_step  # fmt: skip
    time_disturbance(1, mid, clock.dt, world, ps)
    out["disturbance"] = median_time(lambda: time_disturbance(steps, mid, clock.dt, world, ps),
                                     repeats) * per_step  # fmt: skip
    c = state.recorder.counters
    time_plant(1, mid, clock.dt, plant, ps, state.controller, c)
    out["plant step"] = (
        median_time(
            lambda: time_plant(steps, mid, clock.dt, plant, ps, state.controller, c), repeats
        )
        * per_step
    )
    # The whole loop over the same number of steps, from the same (restored) point.
    clock2, plant2, world2, team2, state2, log2 = setup(scenario)
    run_steps(0, mid, clock2, plant2, world2, team2, state2, log2)
    span = min(steps, clock2.steps - mid)
    whole = (
        median_time(
            lambda: run_steps(mid, mid + span, clock2, plant2, world2, team2, state2, log2), repeats
        )
        * 1e9
        / (n * span)
    )  # the same span again each time: the state goes on from where it was
    out["rest of the loop (whole - stages)"] = whole - sum(out.values())
    out["(whole loop, measured)"] = whole
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+",
                        default=["paper-ecbf", "swarm-100", "swarm-1000"])  # fmt: skip
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    flops, copied = machine(args.repeats)
    print(f"machine: {flops:.2f} multiply-adds/ns (4 chains, one core), "
          f"{copied:.1f} bytes copied/ns")  # fmt: skip
    tables = {name: breakdown(name, args.repeats) for name in args.scenarios}
    rows = list(next(iter(tables.values())))
    width = max(len(r) for r in rows)
    print(f"{'ns per agent-step':<{width}}  " + "  ".join(f"{n:>12}" for n in tables))
    for row in rows:
        print(f"{row:<{width}}  " + "  ".join(f"{tables[n][row]:12.1f}" for n in tables))


if __name__ == "__main__":
    main()
