"""Speed and memory figures of the core (issue: safehull core).

Run:  python benchmarks/bench_core.py  [--repeats 7]

Every figure is the median of several runs, printed beside a baseline measured in the same
run (these machines are noisy: read the ratios):

1. engine time of paper-ecbf (3 followers, 100 s, dt = 1 ms) against paper-nominal (same
   loop without the filter) and against real time;
2. the per-follower safety filter (8 pair rows + box: rows built and QP solved) inside
   compiled code, cold (no remembered active set) and warm (the last period's set
   remembered), against quadprog called on the same problems;
3. compile time with an empty cache, and the load time from the cache afterwards;
4. ``safehull run paper-ecbf`` end to end (new process, warm cache, figures included);
5. peak memory of that run;
6. paper-ecbf against an independent NumPy implementation of the paper
   (tests/sim/paper_reference.py: the same equations, quadprog for the QP) in the same run:
   the engine's speed-up, and how far the two trajectories are apart.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numba as nb
import numpy as np

import safehull
from safehull.control.ecbf import downwash_metric, ecbf_row
from safehull.control.qp import solve_safety_qp
from safehull.control.qp_dual import make_workspace
from safehull.control.qp_warm import LAST, NO_SET, OTHER, make_active_sets
from safehull.sim.drive import run_engine


def median_of(values):
    return statistics.median(values)


def bench_engine(repeats: int) -> dict:
    out = {}
    for name in ("paper-nominal", "paper-ecbf", "paper-ecbf-smooth"):
        scenario = safehull.load_scenario(name)
        run_engine(scenario, chunks=1)  # load from the cache
        out[name] = median_of([run_engine(scenario, chunks=1).wall_time_s for _ in range(repeats)])
    return out


@nb.njit(cache=True, _nrt=False)
def _build_rows(c, xs, vs, drag, metric, y0s, normals, rhs, rows):
    """Follower 0's ECBF rows against its 8 neighbours in case c (worst-case margin)."""
    m = 0
    for j in range(1, xs.shape[1]):
        ecbf_row(
            xs[c, 0],
            vs[c, 0],
            xs[c, j],
            vs[c, j],
            drag,
            drag,
            metric,
            2.0,
            2.0,
            3.0,
            0.5,
            0.555,
            y0s[c, 1],
            rows[m],
        )
        for k in range(3):
            normals[m, k] = rows[m, k]
        rhs[m] = rows[m, 3]
        m += 1
    return m


@nb.njit(cache=True, inline="always")
def _filter_case(c, xs, vs, drag, metric, lo, hi, y0s, normals, rhs, rows, ws, out, jammed,
                 memory, cold):  # fmt: skip
    """Follower 0's rows against its 8 neighbours in case c, and the QP (62) (``jammed``:
    as for a follower whose last QP was infeasible; ``cold``: with no remembered active
    set, else with ``memory`` as the last call left it)."""
    m = _build_rows(c, xs, vs, drag, metric, y0s, normals, rhs, rows)
    if cold:
        memory[LAST], memory[OTHER] = NO_SET, NO_SET
    solve_safety_qp(normals, rhs, m, lo, hi, y0s[c, 0], out, ws, jammed, memory)
    return out[0]


@nb.njit(cache=True, _nrt=False)
def _filter_loop(xs, vs, drag, metric, lo, hi, y0s, normals, rhs, rows, ws, out, memory):
    """Every case once, cold (``y0s[c, 1]`` is a zero vector: no own estimate in the
    margin)."""
    acc = 0.0
    for c in range(xs.shape[0]):
        acc += _filter_case(c, xs, vs, drag, metric, lo, hi, y0s, normals, rhs, rows, ws, out,
                            False, memory, True)  # fmt: skip
    return acc


@nb.njit(cache=True, _nrt=False)
def _filter_repeat(c, reps, xs, vs, drag, metric, lo, hi, y0s, normals, rhs, rows, ws, out,
                   memory, jammed, cold):  # fmt: skip
    """One case ``reps`` times: per-case timing from Python with the call overhead amortized
    (``cold`` False: from the second call on, the last call's active set is remembered, as
    for a follower whose set did not change since the last period)."""
    acc = 0.0
    for _ in range(reps):
        acc += _filter_case(c, xs, vs, drag, metric, lo, hi, y0s, normals, rhs, rows, ws, out,
                            jammed, memory, cold)  # fmt: skip
    return acc


def _filter_cases(count: int, rng) -> tuple:
    """Follower 0 amid 8 neighbours 2.2-8 m away (D_s = 2 m), moving at up to 2 m/s, with
    a nominal command of a few m/s^2: what a follower in a dense team sees each period."""
    xs = np.zeros((count, 9, 3))
    vs = rng.uniform(-2.0, 2.0, size=(count, 9, 3))
    directions = rng.normal(size=(count, 8, 3))
    directions /= np.linalg.norm(directions, axis=2, keepdims=True)
    xs[:, 1:] = directions * rng.uniform(2.2, 8.0, (count, 8, 1)) * np.array([1, 1, 1.5])
    y0s = np.zeros((count, 2, 3))
    y0s[:, 0] = rng.normal(scale=2.0, size=(count, 3))
    return xs, vs, y0s


def bench_filter(repeats: int) -> dict:
    import quadprog

    rng = np.random.default_rng(1)
    count = 20000
    xs, vs, y0s = _filter_cases(count, rng)
    drag = np.array([-0.1, -0.1, -0.05])
    metric = downwash_metric(1.5)
    lo, hi = -5.0 * np.ones(3), 5.0 * np.ones(3)
    normals, rhs, rows = np.zeros((8, 3)), np.zeros(8), np.zeros((8, 4))
    ws, out, memory = make_workspace(8), np.zeros(3), make_active_sets(1)[0]
    args = (xs, vs, drag, metric, lo, hi, y0s, normals, rhs, rows, ws, out, memory)
    _filter_loop(*args)
    per_call = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        _filter_loop(*args)
        per_call.append((time.perf_counter() - t0) / count)
    # Per-case times (each case 400 times in compiled code), for the median and the tail.
    reps = 400
    _filter_repeat(0, 1, *args, False, True)
    _filter_repeat(0, 1, *args, False, False)
    per_case, warm, jammed = [], [], []
    for c in range(2000):
        t0 = time.perf_counter()
        _filter_repeat(c, reps, *args, False, True)
        per_case.append((time.perf_counter() - t0) / reps)
        t0 = time.perf_counter()  # the last period's active set remembered (warm path)
        _filter_repeat(c, reps, *args, False, False)
        warm.append((time.perf_counter() - t0) / reps)
        t0 = time.perf_counter()  # as in a lasting jam: the last period was infeasible too
        _filter_repeat(c, reps, *args, True, True)
        jammed.append((time.perf_counter() - t0) / reps)
    per_case, warm, jammed = np.array(per_case), np.array(warm), np.array(jammed)

    # Baseline: quadprog on the same problems (rows built once, outside the timing).
    problems = []
    for c in range(2000):
        _build_rows(c, xs, vs, drag, metric, y0s, normals, rhs, rows)
        C = np.vstack([-normals, -np.eye(3), np.eye(3)]).T.copy()
        b = np.concatenate([-rhs, -hi, lo])
        problems.append((C, b, y0s[c, 0].copy()))
    eye = np.eye(3)
    statuses = []
    for c in range(2000):
        _build_rows(c, xs, vs, drag, metric, y0s, normals, rhs, rows)
        status, *_ = solve_safety_qp(normals, rhs, 8, lo, hi, y0s[c, 0], out, ws, False,
                                     make_active_sets(1)[0])  # fmt: skip
        statuses.append((status, not np.allclose(out, y0s[c, 0])))
    baseline = []
    for _ in range(max(3, repeats // 2)):
        t0 = time.perf_counter()
        for C, b, y0 in problems:
            try:
                quadprog.solve_qp(eye, y0, C, b)
            except ValueError:
                pass
        baseline.append((time.perf_counter() - t0) / len(problems))
    status = np.array([st for st, _ in statuses])
    return {
        "filter_mean_s": median_of(per_call),
        "quadprog_s": median_of(baseline),
        "filter_s": float(np.median(per_case)),
        "filter_p99_s": float(np.quantile(per_case, 0.99)),
        "feasible_median_s": float(np.median(per_case[status == 0])),
        "warm_median_s": float(np.median(warm[status == 0])),
        "warm_p99_s": float(np.quantile(warm[status == 0], 0.99)),
        "feasible_p99_s": float(np.quantile(per_case[status == 0], 0.99)),
        "infeasible_median_s": float(np.median(per_case[status != 0]))
        if np.any(status != 0)
        else float("nan"),
        "infeasible_p99_s": float(np.quantile(per_case[status != 0], 0.99))
        if np.any(status != 0)
        else float("nan"),
        "jammed_median_s": float(np.median(jammed[status != 0]))
        if np.any(status != 0)
        else float("nan"),
        "modified": np.mean([mod for _, mod in statuses]),
        "infeasible": np.mean([st != 0 for st, _ in statuses]),
    }


def bench_reference(repeats: int, horizon: float) -> dict:
    """paper-ecbf over ``horizon`` s: the engine (median of ``repeats``) and the NumPy
    reference (once), their ratio, and the largest difference of their logs."""
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests" / "sim"))
    from paper_reference import run_reference

    from safehull.sim.counters import C_MIN_MARGIN

    scenario = safehull.load_scenario("paper-ecbf", {"time.horizon_s": horizon})
    run = run_engine(scenario, chunks=1)
    engine = median_of([run_engine(scenario, chunks=1).wall_time_s for _ in range(repeats)])
    ref = run_reference(scenario)
    return {
        "engine_s": engine,
        "reference_s": ref.wall_s,
        "max_dx_m": float(np.abs(np.asarray(run.log.x) - ref.x).max()),
        "max_du": float(np.abs(np.asarray(run.log.u) - ref.u).max()),
        "margins_m": (float(run.state.recorder.counters[C_MIN_MARGIN]), ref.min_margin),
    }


def bench_log_memory() -> dict:
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for label, log_dt in (("100 Hz", 0.01), ("1 kHz", 0.001)):
            res = safehull.simulate(safehull.load_scenario("paper-ecbf", {"time.log_dt_s": log_dt}))
            res.save(Path(tmp) / label.replace(" ", ""))
            disk = (Path(tmp) / label.replace(" ", "") / "result.h5").stat().st_size
            out[label] = (sum(a.nbytes for a in res.arrays.values()) / 1e6, disk / 1e6)
    return out


def _run_cli(env, out_dir) -> tuple[float, dict, int]:
    t0 = time.perf_counter()
    cmd = [
        sys.executable,
        "-c",
        "import resource, sys; from safehull.cli.main import main; rc = main(sys.argv[1:]); "
        "print('MAXRSS', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss); sys.exit(rc)",
        "run",
        "paper-ecbf",
        "--out",
        str(out_dir),
        "--quiet",
    ]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
    elapsed = time.perf_counter() - t0
    rss_kb = int(proc.stdout.split("MAXRSS")[-1].strip())
    metrics = json.loads((Path(out_dir) / "metrics.json").read_text())
    return elapsed, metrics, rss_kb


def bench_cli_and_compile(repeats: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        cold_env = {**os.environ, "NUMBA_CACHE_DIR": str(Path(tmp) / "cache")}
        _, cold, _ = _run_cli(cold_env, Path(tmp) / "cold")
        _, warm, _ = _run_cli(cold_env, Path(tmp) / "warm")
        end_to_end, rss = [], []
        for k in range(repeats):
            elapsed, _, rss_kb = _run_cli(cold_env, Path(tmp) / f"e2e{k}")
            end_to_end.append(elapsed)
            rss.append(rss_kb)
    return {
        "compile_cold_s": cold["compile_time_s"],
        "cache_load_s": warm["compile_time_s"],
        "end_to_end_s": median_of(end_to_end),
        "peak_rss_mb": max(rss) / 1024,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--skip-cli", action="store_true", help="skip 3-5 (subprocesses)")
    parser.add_argument("--reference-horizon", type=float, default=100.0, metavar="S",
                        help="simulated seconds of 6. (0: skip it)")  # fmt: skip
    args = parser.parse_args()
    print(
        f"safehull {safehull.__version__}, numba {nb.__version__}, {os.cpu_count()} cores; "
        f"median of {args.repeats}"
    )

    eng = bench_engine(args.repeats)
    ecbf, nominal = eng["paper-ecbf"], eng["paper-nominal"]
    print("\n1. engine, 100 s simulated at dt = 1 ms (100 000 steps, 3 followers)")
    for name, sec in eng.items():
        print(
            f"   {name:<18} {sec * 1e3:7.1f} ms   {100.0 / sec:7.0f} x real time   "
            f"{sec / 1e5 * 1e9:6.0f} ns/step   ({sec / nominal:4.2f} x paper-nominal)"
        )
    verdict = "meets" if ecbf <= 0.1 else f"misses by {ecbf / 0.1:.2f}x"
    print(f"   target paper-ecbf <= 100 ms (>= 1000 x real time): {verdict}")

    flt = bench_filter(args.repeats)
    print("\n2. per-follower filter: 8 ECBF rows built + QP (62) with the box, compiled")
    print(
        f"   cases: {100 * flt['modified']:.0f} % modified, {100 * flt['infeasible']:.1f} % "
        "infeasible (minimal-violation path)"
    )
    print(
        f"   safehull    median {flt['filter_s'] * 1e9:5.0f} ns per follower and period "
        f"(feasible {flt['feasible_median_s'] * 1e9:.0f}, infeasible "
        f"{flt['infeasible_median_s'] * 1e9:.0f}; p99 {flt['filter_p99_s'] * 1e9:.0f}; "
        f"mean {flt['filter_mean_s'] * 1e9:.0f})"
    )
    feasible = flt["feasible_median_s"]
    print(
        f"   warm path (the last period's active set remembered): feasible median "
        f"{flt['warm_median_s'] * 1e9:.0f} ns, p99 {flt['warm_p99_s'] * 1e9:.0f} ns, "
        f"{feasible / flt['warm_median_s']:.2f} x faster than cold (target <= 150 ns)"
    )
    print(
        f"   infeasible as in a lasting jam (the LP first): median "
        f"{flt['jammed_median_s'] * 1e9:.0f} ns, {flt['jammed_median_s'] / feasible:.1f} x the "
        f"feasible median (goal 3 x; cold {flt['infeasible_median_s'] / feasible:.1f} x)"
    )
    print(
        f"   quadprog    mean   {flt['quadprog_s'] * 1e9:5.0f} ns (solve only, from Python)   "
        f"ratio {flt['quadprog_s'] / flt['filter_mean_s']:.0f} x the mean"
    )
    verdict = "meets" if flt["filter_s"] <= 0.5e-6 else "misses"
    print(f"   target <= 500 ns: {verdict}")
    in_loop = (ecbf - nominal) / (3 * 1e5)
    print(
        f"   in the paper-ecbf loop (2 rows): {in_loop * 1e9:.0f} ns per follower and period "
        "(engine difference to paper-nominal)"
    )

    if args.reference_horizon > 0:
        ref = bench_reference(args.repeats, args.reference_horizon)
        ratio = ref["reference_s"] / ref["engine_s"]
        print(f"\n6. paper-ecbf over {args.reference_horizon:g} s against the NumPy reference")
        print(
            f"   engine {ref['engine_s'] * 1e3:.1f} ms (median), reference "
            f"{ref['reference_s']:.1f} s: {ratio:.0f} x (target >= 250 x)"
        )
        print(
            f"   apart by at most {ref['max_dx_m']:.1e} m in x, {ref['max_du']:.1e} m/s^2 in u; "
            "min margin {:.12f} / {:.12f} m".format(*ref["margins_m"])
        )

    log = bench_log_memory()
    print("\n5a. logged data of a 100 s run (3 followers), in memory and in result.h5")
    for rate, (mem, disk) in log.items():
        print(f"   log at {rate:>6}: {mem:6.1f} MB in memory, {disk:6.1f} MB on disk (gzip)")

    if not args.skip_cli:
        cli = bench_cli_and_compile(max(3, args.repeats // 2))
        print("\n3. compilation (empty cache) and cache load")
        print(
            f"   compile {cli['compile_cold_s']:.1f} s (target <= 30 s), "
            f"load from cache {cli['cache_load_s'] * 1e3:.0f} ms"
        )
        print("\n4. `safehull run paper-ecbf` end to end, warm cache, figures included")
        print(f"   {cli['end_to_end_s']:.2f} s (target <= 5 s)")
        print(
            f"\n5b. peak memory of that process: {cli['peak_rss_mb']:.0f} MB (Python, numba/LLVM "
            "and matplotlib included; the logs are 5a)"
        )


if __name__ == "__main__":
    main()
