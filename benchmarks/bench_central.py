"""The centralized filter's cost against N, beside the decentralized one's, on the same run.

The jammed lattice of bench_large.py (N followers 2.5 m apart for D_s = 2 m, sensing
radius 3.6 m, paper-ecbf's disturbance): every pair row binds or nearly. For each N:

- decentralized (``safety.method = "ecbf"``, the paper's split): the compiled loop's time
  per control period (plant steps, observers, every follower's QP), the median of repeats;
- centralized (``"centralized"``): the whole period (the laws, the team's QP, the commit
  and the plant steps) and the team QP alone per period (median and p99 over the run; the
  periods whose box projection meets every row need no solver), Clarabel's iterations a
  solve;
- Clarabel (the team QP's solver) against OSQP (``pip install safehull[bench]``) on the
  team QPs recorded from the run (every tenth period that needed a solver), each cold,
  and OSQP warm-started along them in order: median and p99 time, the largest row
  violation.

Both columns on the same machine in the same process: quote the ratios.

    python benchmarks/bench_central.py [--sizes 3 10 30 100 300 1000] [--horizon 0.3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from bench_large import lattice_scenario

from safehull.config.schema import ScenarioConfig
from safehull.control.team_qp import TeamQP
from safehull.scenario.build import build_scenario
from safehull.sim.central import run_central
from safehull.sim.drive import run_engine


def with_method(scenario, method: str):
    cfg = scenario.config.model_dump(exclude_none=True)
    cfg["safety"]["method"] = method
    return build_scenario(ScenarioConfig.model_validate(cfg), allow_unsafe_start=True)


class RecordingQP(TeamQP):
    """A TeamQP that keeps every tenth solver call's QP (the matrix, bounds and nominal)."""

    def __init__(self, n):
        super().__init__(n)
        self.recorded = []
        self._calls = 0

    def _qp(self, pattern, normals, b, y0, bound):
        if self._calls % 10 == 0:
            G, h = pattern.inequalities(normals, b, bound)
            self.recorded.append((G.copy(), h.copy(), y0.copy(), int(np.isfinite(b).sum())))
        self._calls += 1
        return super()._qp(pattern, normals, b, y0, bound)


def compare_solvers(recorded):
    """Clarabel cold, OSQP cold and OSQP warm (along the recorded sequence) on the same
    QPs: times (s) and the largest violation of a row or the box."""
    import clarabel
    from scipy import sparse

    out = {"clarabel": ([], []), "osqp cold": ([], []), "osqp warm": ([], [])}
    try:
        import osqp
    except ImportError:
        osqp = None
    warm = None
    for G, h, y0, _ in recorded:
        dim = y0.size
        P = sparse.identity(dim, format="csc")
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        began = time.perf_counter()
        x = np.asarray(clarabel.DefaultSolver(P, -y0, G, h, [clarabel.NonnegativeConeT(h.size)],
                                              settings).solve().x)  # fmt: skip
        out["clarabel"][0].append(time.perf_counter() - began)
        out["clarabel"][1].append(max(0.0, float((G @ x - h).max())))
        if osqp is None:
            continue
        A = _int32(G)
        for kind in ("osqp cold", "osqp warm"):
            solver = osqp.OSQP()
            began = time.perf_counter()
            solver.setup(_int32(P), -y0, A, np.full(h.size, -np.inf), h, verbose=False,
                         eps_abs=1e-7, eps_rel=1e-7, polishing=True, max_iter=20000)  # fmt: skip
            if kind == "osqp warm" and warm is not None and warm.size == dim:
                solver.warm_start(x=warm)
            result = solver.solve(raise_error=False)
            out[kind][0].append(time.perf_counter() - began)
            out[kind][1].append(max(0.0, float((G @ result.x - h).max())))
            if kind == "osqp warm":
                warm = result.x
    return out


def _int32(M):
    from scipy import sparse

    M = sparse.csc_matrix(M)
    M.indices, M.indptr = M.indices.astype(np.int32), M.indptr.astype(np.int32)
    return M


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[3, 10, 30, 100, 300, 1000])
    ap.add_argument("--horizon", type=float, default=0.3)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    print(f"{'N':>5} {'decentral us/period':>20} {'central us/period':>18} {'ratio':>7} "
          f"{'team QP median/p99 ms':>22} {'solver calls':>12} {'iter/solve':>10}   "
          "cold/warm on recorded QPs: median / p99 ms, worst row")  # fmt: skip
    for n in args.sizes:
        base = lattice_scenario(n, args.horizon, 3.6, disturbed=True)
        decentral = with_method(base, "ecbf")
        central = with_method(base, "centralized")
        periods = decentral.steps // decentral.control_every + 1
        run_engine(decentral)  # compiled (cached) once
        times = []
        for _ in range(args.repeats):
            began = time.perf_counter()
            run_engine(decentral)
            times.append(time.perf_counter() - began)
        d_us = 1e6 * float(np.median(times)) / periods
        qp = RecordingQP(n)
        run = run_central(central, team_qp=qp)
        c_us = 1e6 * run.wall_time_s / periods
        solve = np.array(qp.solve_times) * 1e3
        solver = "; ".join(
            f"{kind} {1e3 * np.median(t):.3g}/{1e3 * np.percentile(t, 99):.3g} {max(v):.0e}"
            for kind, (t, v) in compare_solvers(qp.recorded).items() if t
        )  # fmt: skip
        print(f"{n:5d} {d_us:20.1f} {c_us:18.1f} {c_us / d_us:7.1f} "
              f"{np.median(solve):10.3f}/{np.percentile(solve, 99):<11.3f} "
              f"{qp.stats['solves']:>12} "
              f"{qp.stats['iterations'] / max(1, qp.stats['solves']):10.1f}   {solver}",
              flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
