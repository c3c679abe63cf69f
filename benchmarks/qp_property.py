"""Property run of the certified QP (62): 10^6 hostile instances judged independently.

Run:  python benchmarks/qp_property.py  [--instances 1000000] [--workers 2] [--seed 0]

Each instance (14 kinds: thin slabs, nearly parallel and opposite rows, duplicated and zero
rows, degenerate vertices, wedges, the line of three followers; scales 1e-8..1e8) is solved
by ``solve_safety_qp`` and judged by ``tests/control/qp_reference.judge``: HiGHS for the minimal
violation, daqp for the projection, KKT by non-negative least squares, and exact
60-digit enumeration where those are inconclusive. Prints the wrong answers per kind (the
target is zero), how often the fast path's certificate failed, and the statuses.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests" / "control"))


def _run(args: tuple[int, int, int]) -> tuple[Counter, Counter, list]:
    import numpy as np
    from qp_reference import KINDS, judge, random_instance

    from safehull.control.qp import solve_safety_qp
    from safehull.control.qp_dual import make_workspace

    seed, start, count = args
    rng = np.random.default_rng([seed, start])
    from safehull.control.qp_warm import make_active_sets

    ws, out, memory = make_workspace(12), np.zeros(3), make_active_sets(1)[0]
    tally, statuses, wrong = Counter(), Counter(), []
    for trial in range(start, start + count):
        kind = KINDS[trial % len(KINDS)]
        G, h, lo, hi, y0 = random_instance(rng, kind)
        # every other instance as for a follower whose last QP was infeasible (the LP first);
        # the warm path tries the last instance's set, which must be refused unless right
        status, slack, fallback = solve_safety_qp(G, h, len(h), lo, hi, y0, out, ws,
                                                  trial % 2 == 1, memory)  # fmt: skip
        statuses[("OPTIMAL", "RELAXED", "FAILED")[status]] += 1
        tally["fallback"] += bool(fallback)
        why = judge(G, h, lo, hi, y0, status, slack, out.copy())
        if why:
            wrong.append((trial, kind, why))
    return tally, statuses, wrong


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--instances", type=int, default=1_000_000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    chunk = 5000
    jobs = [(args.seed, s, min(chunk, args.instances - s)) for s in range(0, args.instances, chunk)]
    t0 = time.perf_counter()
    tally, statuses, wrong = Counter(), Counter(), []
    with ProcessPoolExecutor(args.workers) as pool:
        for t, s, w in pool.map(_run, jobs):
            tally += t
            statuses += s
            wrong += w
    elapsed = time.perf_counter() - t0
    print(f"{args.instances} instances (seed {args.seed}) judged in {elapsed:.0f} s")
    print(f"  statuses: {dict(statuses)}")
    print(f"  fast path refuted by its certificate: {tally['fallback']}")
    by_kind = Counter(kind for _, kind, _ in wrong)
    print(f"  wrong answers: {len(wrong)} {dict(by_kind)}")
    for trial, kind, why in wrong[:20]:
        print(f"    #{trial} {kind}: {why}")


if __name__ == "__main__":
    main()
