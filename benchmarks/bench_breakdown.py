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
the machine does in that time; and beside each stage its floor: the work its formulas need
at the mid-horizon state (:func:`stage_work`: neighbours, leaders, candidates, rows and
active rows counted from the state) at the vectorized rates of a dot product and a copy
in L1 (:func:`fast_rates`), so the distance from the limit reads as a ratio. A floor counts
a square root, a division or a power as one multiply-add and no branch, load latency or
bookkeeping: no code reaches it.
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
from safehull.control.qp_warm import LAST
from safehull.control.rows import append_pair_row
from safehull.control.team import follower_design, hear
from safehull.sim.assemble import setup
from safehull.sim.loop import advance_disturbance, broadcast, run_steps, step_metrics
from safehull.sim.plant_types import POINT_MASS_RK4, advance_plant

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


@nb.njit(cache=True, _nrt=False, fastmath=True)
def dot_loop(n, a, b):
    """n dot products of two arrays in L1, reassociated (fastmath) so that they vectorize:
    the multiply-add rate that vectorized code could reach."""
    s = 0.0
    for r in range(n):
        a[r % 5] += 1e-300  # a new dot each time (not folded)
        for k in range(a.shape[0]):
            s += a[k] * b[k]
    return s


@nb.njit(cache=True, _nrt=False)
def copy_loop(n, src, dst):
    """n copies between two arrays in L1."""
    for r in range(n):
        dst[r % 7] += 1.0
        for k in range(src.shape[0]):
            dst[k] = src[k]
    return dst[0]


def fast_rates(repeats: int) -> tuple[float, float]:
    """(multiply-adds per ns of a vectorized dot product in L1, bytes copied per ns in L1):
    rates no scalar stage reaches, so the floors below are lower bounds."""
    a, b = np.ones(2048), np.ones(2048)
    n = 20000
    dot_loop(10, a, b)
    fma = a.shape[0] * n / (median_time(lambda: dot_loop(n, a, b), repeats) * 1e9)
    copy_loop(10, a, b)
    moved = 2 * a.nbytes * n / (median_time(lambda: copy_loop(n, a, b), repeats) * 1e9)
    return fma, moved


def stage_work(team, world, plant, state) -> dict:
    """Each stage's unavoidable work per follower (per control period; per plant step for
    the recorder, the disturbance and the plant) as (multiply-adds, bytes moved), counted
    from its formulas at the mid-horizon state, a square root, a division or a power
    counted as one multiply-add (they cost 4-20), no branch, no load, no bookkeeping: at
    the vectorized rates, a floor no code reaches.

    n_g graph neighbours, n_l leaders, n_s sensing candidates, m safety rows and q active
    rows per follower, from the state (means); the disturbance's sinusoids from the world."""
    d = team.design
    n_g = float(np.mean(np.diff(d.neighbour_ptr)))
    n_l = float(np.mean(np.diff(d.leader_ptr)))
    n_s = float(np.mean(np.diff(team.sensed_ptr)))
    m = float(np.mean(state.controller.report.rows))
    q = float(np.mean(np.maximum(state.controller.active_sets[:, LAST], 0)))
    modes = world.amplitude.shape[1]
    return {
        # x, v, v_hat of each neighbour and its weight; p, q of each leader and its weight;
        # x, v, drag, alpha, age of each candidate: each read once and written once
        "messages": (0.0, 2 * 8 * (10 * n_g + 7 * n_l + 11 * n_s)),
        # (23): one weighted sum per axis; (24): two signed powers per axis
        "FTO (24)": (3 * (n_g + n_l) + 3 * 4, 0.0),
        # (35)-(41): the weighted errors in x and v, then k3, k4 and the drag per axis
        "nominal (41)": (6 * (n_g + n_l) + 3 * 6, 0.0),
        # the radius test per candidate (difference, metric, dot); per row the barrier (48),
        # its derivative and (58)'s terms
        "ECBF rows": (6 * n_s + 20 * m, 0.0),
        # the warm path: the set's Gram system and y (q <= 3), each row checked once
        "QP (62)": (3 * m + 2 * q * q + 6 * q, 0.0),
        # (17) per axis: the 3x3 transition times the state, the input's column
        "ESO (17)": (3 * 12, 0.0),
        # each listed pair once (i < j): difference, metric, dot
        "recorder": (0.5 * n_s * 7, 0.0),
        # two half steps of each sinusoid per axis, a 2x2 rotation each
        "disturbance": (2 * modes * 3 * 4, 0.0),
        # RK4 of (2): four stages, per axis the acceleration and both updates
        "plant step": (4 * 3 * 5 if plant.kind in (POINT_MASS_RK4,) else 0.0, 0.0),
    }


def breakdown(name: str, repeats: int, rates: tuple[float, float]) -> tuple[dict, dict]:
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
    floor = {}
    for stage, (fma, moved) in stage_work(team, world, plant, state).items():
        ns = max(fma / rates[0], moved / rates[1])
        per_period = stage not in ("recorder", "disturbance", "plant step")
        floor[stage] = ns / clock.control_every if per_period else ns
    floor["(whole loop, measured)"] = sum(floor.values())
    return out, floor


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+",
                        default=["paper-ecbf", "swarm-100", "swarm-1000"])  # fmt: skip
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    flops, copied = machine(args.repeats)
    rates = fast_rates(args.repeats)
    print(f"machine: {flops:.2f} multiply-adds/ns (scalar, 4 chains, one core), "
          f"{copied:.1f} bytes copied/ns (64 MB); vectorized in L1: {rates[0]:.1f} "
          f"multiply-adds/ns, {rates[1]:.0f} bytes/ns")  # fmt: skip
    tables = {name: breakdown(name, args.repeats, rates) for name in args.scenarios}
    rows = list(next(iter(tables.values()))[0])
    width = max(len(r) for r in rows)
    print(
        "ns per agent-step: measured / floor (the stage's work at the vectorized rates, "
        "stage_work) = how far from the limit"
    )
    print(f"{'':<{width}}  " + "  ".join(f"{n:>24}" for n in tables))
    for row in rows:
        cells = []
        for measured, floor in tables.values():
            if floor.get(row, 0.0) > 0.0:
                ratio = measured[row] / floor[row]
                cells.append(f"{measured[row]:8.1f} / {floor[row]:5.1f} = {ratio:4.0f}x")
            else:
                cells.append(f"{measured[row]:8.1f}{'':>16}")
        print(f"{row:<{width}}  " + "  ".join(f"{c:>24}" for c in cells))


if __name__ == "__main__":
    main()
