"""Sweeps: wall time of many runs of `paper-ecbf` (100 s each) on Dask with one
worker per core, against the same runs one after the other in this process (the
baseline, from the same run), extrapolated to the issue's 1000 runs (target <= 120 s on
this 2-core machine).

    python benchmarks/bench_sweep.py [--runs 200] [--workers 2]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from safehull.sweep import run_sweep


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--runs", type=int, default=200)
    parser.add_argument("--serial-runs", type=int, default=20)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--scenario", default="paper-ecbf")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)

        def spec(name, n):
            path = tmp / f"{name}.toml"
            path.write_text(f'scenario = "{args.scenario}"\n[grid]\nseed = {list(range(n))}\n')
            return path

        began = time.perf_counter()
        run_sweep(spec("serial", args.serial_runs), tmp / "serial", workers=0)
        serial = (time.perf_counter() - began) / args.serial_runs
        began = time.perf_counter()
        counts = run_sweep(spec("dask", args.runs), tmp / "dask", workers=args.workers)
        wall = time.perf_counter() - began
    print(f"{args.scenario}: serial {serial:.3f} s per run (load, simulate, metrics, write; "
          f"{args.serial_runs} runs)")  # fmt: skip
    print(f"Dask, {args.workers} workers: {counts['rows']} runs in {wall:.1f} s "
          f"({wall / args.runs:.3f} s per run, {serial * args.runs / wall:.2f}x the serial "
          f"rate, cluster start included)")  # fmt: skip
    print(f"1000 runs: ~{wall / args.runs * 1000:.0f} s extrapolated (target <= 120 s)")


if __name__ == "__main__":
    main()
