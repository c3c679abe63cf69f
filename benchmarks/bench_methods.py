"""What each safety.method costs per follower and control period, on the same run.

For each method, the engine's wall time (compilation excluded, median of repeats) of the
same scenario, divided by followers x control periods, and its ratio to the paper's ECBF.
The plant, the observers and the nominal law are the same in every run, so the differences
are the filter's (rows and QP, or the potential fields' sum). A mean over the run, not a
per-tick distribution: the compiled loop keeps no per-tick clock.

    python benchmarks/bench_methods.py [--scenarios crowd-pillars paper-ecbf] [--repeats 5]
"""

from __future__ import annotations

import argparse

from bench_large import engine_time

import safehull

METHODS = ("ecbf", "hocbf", "braking", "apf", "bvc")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--scenarios", nargs="+", default=["crowd-pillars", "paper-ecbf"])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    print(f"safehull {safehull.__version__}; engine time per follower and control period, "
          f"median of {args.repeats}")  # fmt: skip
    for name in args.scenarios:
        base = None
        for method in METHODS:
            overrides = {"safety.method": method}
            if method == "hocbf":
                overrides["safety.hocbf_gains"] = [2.0, 1.0]  # the ECBF's start set
            sc = safehull.load_scenario(name, overrides)
            periods = sc.steps * sc.dt / sc.control_dt
            per = engine_time(sc, args.repeats) / (sc.n_followers * periods) * 1e9
            base = base or per
            print(f"  {name:16s} {method:8s} {per:9.0f} ns   {per / base:5.2f} x ecbf", flush=True)


if __name__ == "__main__":
    main()
