"""What a first compilation costs with numba's own inliner and with safehull's
(src/safehull/_numba_inlining.py: the fresh callee IR handed on without numba's copies).

Each repeat compiles the simulator's loop for a scenario from an empty cache, in a fresh
process, once with each inliner (interleaved: the machine's speed drifts from minute to
minute), then runs the whole scenario and keeps its log; the two logs must be equal
(the same code). Prints each compile's wall time, the medians and their ratio.

    python benchmarks/bench_compile.py [--scenario paper-ecbf] [--repeats 1]

Minutes a compile on a 2-core machine: one repeat is the default.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from safehull._numba_inlining import STOCK_VARIABLE

_CHILD = """
import sys, time
import numpy as np
import safehull
from safehull.sim.assemble import setup
from safehull.sim.loop import run_steps
scenario = safehull.load_scenario(sys.argv[1])
clock, plant, world, team, state, log = setup(scenario, None)
began = time.perf_counter()
run_steps(0, 0, clock, plant, world, team, state, log)
compiled = time.perf_counter() - began
run_steps(0, clock.steps + 1, clock, plant, world, team, state, log)
np.savez(sys.argv[2], **{f: getattr(log, f) for f in log._fields
                         if isinstance(getattr(log, f), np.ndarray)})
print(compiled)
"""


def compile_once(scenario: str, stock: bool, folder: Path) -> tuple[float, dict]:
    """Seconds the loop's first compilation took in a fresh process and empty cache, and
    the run's log arrays."""
    cache, out = folder / "cache", folder / "log.npz"
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), SAFEHULL_THREADS="1")
    env[STOCK_VARIABLE] = "1" if stock else "0"
    done = subprocess.run([sys.executable, "-c", _CHILD, scenario, str(out)], env=env,
                          check=True, capture_output=True, text=True)  # fmt: skip
    with np.load(out) as arrays:
        return float(done.stdout.strip().splitlines()[-1]), {k: arrays[k] for k in arrays.files}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="paper-ecbf")
    parser.add_argument("--repeats", type=int, default=1)
    args = parser.parse_args()
    times = {"numba's inliner": [], "safehull's inliner": []}
    for repeat in range(args.repeats):
        logs = {}
        for name, stock in (("numba's inliner", True), ("safehull's inliner", False)):
            with tempfile.TemporaryDirectory() as folder:
                seconds, logs[name] = compile_once(args.scenario, stock, Path(folder))
            times[name].append(seconds)
            print(f"repeat {repeat + 1}: {name:<19} {seconds:7.1f} s", flush=True)
        a, b = logs.values()
        same = a.keys() == b.keys() and all(np.array_equal(a[k], b[k], equal_nan=True) for k in a)
        print(f"repeat {repeat + 1}: the two runs' logs {'equal' if same else 'DIFFER'}")
        if not same:
            raise SystemExit(1)
    stock, ours = (statistics.median(v) for v in times.values())
    print(
        f"{args.scenario}: the loop's first compilation, median of {args.repeats}: "
        f"numba's inliner {stock:.1f} s, safehull's {ours:.1f} s ({stock / ours:.2f}x)"
    )


if __name__ == "__main__":
    main()
