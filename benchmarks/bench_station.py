"""The ground station in real time: a flight of the experiment on loopback with
three simulated PX4 vehicles (separate processes), from its record.

Prints the per-tick computation (team tick + setpoints) median and p99, the tick jitter
p99 (|dt - 1/rate|), deadline misses (dt > 1.5 / rate) and how far the flight went from the
simulator's run of the same scenario, the TIMESYNC link round trip and the age of the
state each tick used. Targets: compute p99 <= 200 us for 3 vehicles, jitter p99
<= 1 ms, round trip p99 <= 5 ms.

With ``--side-by-side`` the same flight is flown twice in the same run, by the central
station and by per-vehicle follower processes (``safehull follower``), and compared.

With ``--loaded`` the same flight is flown four times in the same run: idle; idle with every
PX4 stream kept (the station's tick under a real vehicle's whole traffic); beside a synthetic
load of one busy process per core (an operator's laptop is rarely idle); the same with the
station asking for a short scheduler slice (``scheduler_slice_us``, no privilege); and the
same at SCHED_FIFO. The timing rows are printed side by side (targets loaded: compute
p99 <= 1 ms, jitter p99 <= 2 ms; idle: round trip p99 <= 5 ms).

    python benchmarks/bench_station.py [--horizon 42] [--setpoint attitude|acceleration]
        [--state-rate-hz 250] [--side-by-side | --loaded]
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

    from safehull.station.launch import free_udp_ports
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
        station.controller.tick(0.01 * k, 0.01, x, v)
        station.send_commands()
        costs.append(time.perf_counter() - t0)
    station.close()
    return float(np.median(costs)), float(np.percentile(costs, 99))


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--horizon", type=float, default=42.0)
    parser.add_argument("--scenario", default="experiment", help="e.g. experiment-10")
    parser.add_argument("--setpoint", default="attitude", choices=["attitude", "acceleration"])
    parser.add_argument("--state-rate-hz", type=float, default=50.0)
    parser.add_argument("--side-by-side", action="store_true")
    parser.add_argument("--loaded", action="store_true",
                        help="fly idle, then beside one busy process per core")  # fmt: skip
    args = parser.parse_args()
    if args.loaded:
        return loaded_and_idle(args)
    overrides = [f"time.horizon_s={args.horizon}"]
    scenario = safehull.load_scenario(args.scenario, {"time.horizon_s": args.horizon})
    alone = isolated_tick_cost(scenario)
    flights, gap = {}, None
    with tempfile.TemporaryDirectory() as tmp:
        for per_vehicle in (False, True) if args.side_by_side else (False,):
            flights[per_vehicle] = fly(
                scenario, args.scenario, overrides, None, True, Path(tmp) / f"f{per_vehicle}",
                setpoint=args.setpoint, per_vehicle=per_vehicle,
                vehicle_args=["--state-rate-hz", str(args.state_rate_hz)],
            )  # fmt: skip
        if args.side_by_side:
            gap = _flight_gap(Path(tmp) / "fFalse", Path(tmp) / "fTrue")
    m = flights[False]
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
    if m.get("link_round_trip_p99_s") is not None:
        print(
            f"  link round trip (TIMESYNC) median {m['link_round_trip_median_s'] * 1e3:.2f} ms, "
            f"p99 {m['link_round_trip_p99_s'] * 1e3:.2f} ms (target 5 ms); state age at the "
            f"tick median {m['state_age_median_s'] * 1e3:.2f} ms, p99 "
            f"{m['state_age_p99_s'] * 1e3:.2f} ms (vehicles stream at {args.state_rate_hz:.0f} Hz)"
        )
    if args.side_by_side:
        p = flights[True]
        print("side by side (same run): central station | per-vehicle processes")
        rows = [
            ("status", "status", "{}"),
            ("min safety margin, m", "min_safety_margin_m", "{:.3f}"),
            ("QP infeasible ticks", "qp_infeasible_steps", "{}"),
            ("against the simulator, max m", "simulation_difference_max_m", "{:.3f}"),
            ("against the simulator, rms m", "simulation_difference_rms_m", "{:.3f}"),
            ("compute per tick p99, us", "tick_compute_p99_s", "{:.0f}", 1e6),
            ("tick jitter p99, ms", "tick_jitter_p99_s", "{:.3f}", 1e3),
            ("deadline misses", "deadline_misses", "{}"),
        ]
        for label, key, fmt, *scale in rows:
            a, b = m.get(key), p.get(key)
            if scale and a is not None:
                a, b = a * scale[0], b * scale[0]
            print(f"  {label:<30} {fmt.format(a):>10} | {fmt.format(b):>10}")
        print(f"  peer message age at use p99 (per-vehicle): "
              f"{p['peer_delay_p99_s'] * 1e3:.2f} ms")  # fmt: skip
        print(f"  the two flights' positions differ by max {gap[0]:.3f} m, rms {gap[1]:.3f} m")


#: A busy process that ends with the benchmark however that ends (killed, a timeout's
#: SIGKILL): Linux's parent-death signal where there is one, else it watches its parent.
_SPIN = """
import ctypes, os, signal, sys
parent = int(sys.argv[1])
try:
    ctypes.CDLL(None).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
except (AttributeError, OSError):
    pass
if os.getppid() != parent:
    sys.exit()
while True:
    for _ in range(1_000_000):
        pass
    if os.getppid() != parent:
        sys.exit()
"""


def busy_processes(count: int) -> list:
    """``count`` processes spinning on a core each (a synthetic load); none outlives this
    process."""
    import os
    import subprocess
    import sys

    return [subprocess.Popen([sys.executable, "-c", _SPIN, str(os.getpid())])
            for _ in range(count)]  # fmt: skip


def loaded_and_idle(args) -> None:
    """The same flight idle and beside one busy process per core, in the same run."""
    import os

    overrides = [f"time.horizon_s={args.horizon}"]
    scenario = safehull.load_scenario(args.scenario, {"time.horizon_s": args.horizon})
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        runs = {
            "idle": {},
            "idle, all streams": {"quiet_streams": False},  # every PX4 stream kept
            "loaded": {},
            "loaded, 100 us slice": {"scheduler_slice_us": 100},  # normal priority, no root
            "loaded, SCHED_FIFO": {"realtime_priority": 50},
        }
        for label, settings in runs.items():
            load = busy_processes(os.cpu_count() or 1) if label.startswith("loaded") else []
            try:
                rows[label] = fly(
                    scenario, args.scenario, overrides, None, True, Path(tmp) / label,
                    setpoint=args.setpoint, station_settings=settings,
                    vehicle_args=["--state-rate-hz", str(args.state_rate_hz)],
                )  # fmt: skip
            finally:
                for proc in load:
                    proc.kill()
                    proc.wait()
    n = os.cpu_count()
    print(f"{args.scenario}, {args.horizon:.0f} s, {scenario.n_followers} simulated vehicles, "
          f"one run: idle | idle, every PX4 stream kept (quiet_streams = false) | beside {n} "
          f"busy processes ({n} cores) | the same, the station asking for a 100 us scheduler "
          f"slice | the same, the station at SCHED_FIFO 50")  # fmt: skip
    table = [
        ("status", "status", "{}", 1),
        ("compute per tick median, us", "tick_compute_median_s", "{:.0f}", 1e6),
        ("compute per tick p99, us", "tick_compute_p99_s", "{:.0f}", 1e6),
        ("tick jitter p99, ms", "tick_jitter_p99_s", "{:.2f}", 1e3),
        ("deadline misses", "deadline_misses", "{}", 1),
        ("link round trip median, ms", "link_round_trip_median_s", "{:.2f}", 1e3),
        ("link round trip p99, ms", "link_round_trip_p99_s", "{:.2f}", 1e3),
        ("state age p99, ms", "state_age_p99_s", "{:.2f}", 1e3),
        ("min safety margin, m", "min_safety_margin_m", "{:.3f}", 1),
        ("against the simulator max, m", "simulation_difference_max_m", "{:.3f}", 1),
    ]
    for label, key, fmt, scale in table:
        cells = []
        for run in rows:
            value = rows[run].get(key)
            scaled = value * scale if isinstance(value, float) else value
            cells.append(fmt.format(scaled) if value is not None else "-")
        print(f"  {label:<30} " + " | ".join(f"{c:>10}" for c in cells))


def _flight_gap(a: Path, b: Path) -> tuple[float, float]:
    """Max and rms of |x_a - x_b| over the followers, on a's mission times."""
    import numpy as np

    ra, rb = safehull.load_result(a), safehull.load_result(b)
    t = ra["t"][ra["t"] <= rb["t"][-1]]
    xb = np.stack(
        [np.stack([np.interp(t, rb["t"], rb["x"][:, i, k]) for k in range(3)], -1)
         for i in range(rb["x"].shape[1])], axis=1,
    )  # fmt: skip
    d = np.linalg.norm(ra["x"][: len(t)] - xb, axis=-1)
    return float(d.max()), float(np.sqrt(np.mean(d**2)))


if __name__ == "__main__":
    main()
