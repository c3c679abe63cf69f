"""The ground station in real time (issue 8): a flight of the experiment on loopback with
three simulated PX4 vehicles (separate processes), from its record.

Prints the per-tick computation (team tick + setpoints) median and p99, the tick jitter
p99 (|dt - 1/rate|), deadline misses (dt > 1.5 / rate) and how far the flight went from the
simulator's run of the same scenario. Targets (issue 8): compute p99 <= 200 us for 3
vehicles, jitter p99 <= 1 ms.

    python benchmarks/bench_station.py [--horizon 42] [--setpoint attitude|acceleration]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import safehull
from safehull.station.run import fly


def isolated_tick_cost(scenario, repeats: int = 2000) -> tuple[float, float]:
    """Median and p99 (s) of one tick's computation (team tick and every setpoint,
    sent to closed loopback ports) with nothing else running: the station's own cost."""
    import time

    import numpy as np

    from safehull.station.run import free_udp_ports
    from safehull.station.station import GroundStation
    from safehull.station.vehicles import demo_vehicles, parse_vehicles

    n = scenario.n_followers
    station = GroundStation(scenario, parse_vehicles(demo_vehicles(free_udp_ports(n)), n))
    station.warm_up()
    x = np.asarray(scenario.initial_position, float) + 0.1
    v = np.zeros_like(x)
    for track in station.tracks:
        track.R = np.eye(3)
    costs = []
    for k in range(repeats):
        t0 = time.perf_counter()
        station._tick(0.01 * k, 0.01, x, v)
        station.send_commands()
        costs.append(time.perf_counter() - t0)
    station.close()
    return float(np.median(costs)), float(np.percentile(costs, 99))


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--horizon", type=float, default=42.0)
    parser.add_argument("--scenario", default="experiment", help="e.g. experiment-10")
    parser.add_argument("--setpoint", default="attitude", choices=["attitude", "acceleration"])
    args = parser.parse_args()
    overrides = [f"time.horizon_s={args.horizon}"]
    scenario = safehull.load_scenario(args.scenario, {"time.horizon_s": args.horizon})
    alone = isolated_tick_cost(scenario)
    with tempfile.TemporaryDirectory() as tmp:
        m = fly(
            scenario,
            args.scenario,
            overrides,
            None,
            True,
            Path(tmp) / "flight",
            setpoint=args.setpoint,
        )
    period = 1.0 / m["rate_hz"]
    print(
        f"station alone (no vehicle processes): compute per tick median {alone[0] * 1e6:.0f} us,"
        f" p99 {alone[1] * 1e6:.0f} us"
    )
    print(
        f"{args.scenario}, {args.horizon:.0f} s at {m['rate_hz']:.0f} Hz, "
        f"{scenario.n_followers} simulated vehicles, "
        f"{args.setpoint} setpoints: status {m['status']}"
    )
    print(
        f"  ticks {m['ticks']}, compute per tick median {m['tick_compute_median_s'] * 1e6:.0f} us,"
        f" p99 {m['tick_compute_p99_s'] * 1e6:.0f} us (target 200 us)"
    )
    print(
        f"  tick dt median {m['tick_dt_median_s'] * 1e3:.3f} ms (period {period * 1e3:.1f} ms),"
        f" jitter p99 {m['tick_jitter_p99_s'] * 1e3:.3f} ms (target 1 ms),"
        f" max {m['tick_dt_max_s'] * 1e3:.2f} ms, deadline misses {m['deadline_misses']}"
    )
    print(
        f"  min safety margin {m['min_safety_margin_m']:.3f} m, QP infeasible "
        f"{m['qp_infeasible_steps']}, input violation {m['max_input_violation']:.3g}"
    )
    if m.get("simulation_difference_max_m") is not None:
        print(
            f"  against the simulator: max {m['simulation_difference_max_m']:.3f} m, "
            f"rms {m['simulation_difference_rms_m']:.3f} m"
        )


if __name__ == "__main__":
    main()
