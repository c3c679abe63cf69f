"""Speed of the plants (issue: real quadrotors in the loop).

Run:  python benchmarks/bench_plants.py [--repeats 5]

1. paper-ecbf-rigid (rigid body, 1 kHz plant and attitude loop, 100 s) against the same
   case on the translational model (paper-ecbf-smooth), engine time, median.
2. paper-ecbf-rotorpy for 10 s (RotorPy at 100 Hz, 3 vehicles): real-time factor and steps
   per second and vehicle, against RotorPy stepping alone (no controller) in the same run.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

import safehull
from safehull.sim.drive import run_engine
from safehull.sim.rotorpy_peer import run_peer


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()

    times = {}
    for name in ("paper-ecbf-smooth", "paper-ecbf-rigid"):
        scenario = safehull.load_scenario(name)
        run_engine(scenario, chunks=1)
        times[name] = statistics.median(
            run_engine(scenario, chunks=1).wall_time_s for _ in range(args.repeats)
        )
    rigid, point = times["paper-ecbf-rigid"], times["paper-ecbf-smooth"]
    print(f"1. Case 2, 100 s at 1 kHz, 3 followers, engine time (median of {args.repeats})")
    print(f"   translational  {point * 1e3:7.1f} ms  ({100 / point:5.0f} x real time)")
    print(
        f"   rigid body     {rigid * 1e3:7.1f} ms  ({100 / rigid:5.0f} x real time)  "
        f"{rigid / point:.2f} x the translational; target <= 500 ms: "
        f"{'meets' if rigid <= 0.5 else 'misses'}"
    )

    try:
        from safehull.plant.rotorpy_plant import RotorPyFleet, rotorpy_parameter_set
    except ImportError:
        print("2. RotorPy not installed: pip install 'safehull[rotorpy]'")
        return
    horizon = 10.0
    scenario = safehull.load_scenario("paper-ecbf-rotorpy", {"time.horizon_s": horizon})
    runs = [run_peer(scenario) for _ in range(max(1, args.repeats // 2))]
    wall = statistics.median(r.wall_time_s for r in runs)
    steps = runs[0].steps_done
    n = scenario.n_followers
    fleet = RotorPyFleet(rotorpy_parameter_set("hummingbird"), scenario.initial_position)
    thrust = np.full(n, 0.5 * 9.81)
    attitude = np.tile(np.eye(3), (n, 1, 1))
    t0 = time.perf_counter()
    for _ in range(steps):
        fleet.step(thrust, attitude, scenario.config.time.dt_s)
    alone = time.perf_counter() - t0
    print(f"2. paper-ecbf-rotorpy, {horizon:.0f} s at 100 Hz, {n} RotorPy vehicles")
    print(
        f"   with safehull's controller  {wall:6.2f} s  real-time factor "
        f"{horizon / wall:5.2f}   {steps * n / wall:6.0f} steps/s per vehicle"
    )
    print(
        f"   RotorPy alone, hovering     {alone:6.2f} s  real-time factor "
        f"{horizon / alone:5.2f}   {steps * n / alone:6.0f} steps/s per vehicle"
    )
    print(
        f"   ratio {wall / alone:.2f}: the run costs what RotorPy costs (its adaptive "
        "solve_ivp makes the per-step cost depend on the motion)"
    )


if __name__ == "__main__":
    main()
