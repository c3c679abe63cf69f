"""Large teams: cost per step against N, radius-limited against all pairs.

A team of N followers on a square lattice (2.5 m apart; D_s = 2 m)
inside the square of four leaders cruising along x; graph: the lattice's 4-neighbour
links both ways, each follower on the border hearing its nearest leader. With a sensing
radius of 3.6 m (about 8 sensed neighbours each; checked against the speed bound
safety.sensing_max_speed_m_s by the scenario's rule) against every pair, the same run.

Prints per N: wall time of the engine (median of repeats, compilation excluded),
agent-steps per second (N x plant steps / s), the ratio all-pairs / radius, and the
exponent of cost per step against N fitted over the radius-limited runs (goal <= 1.1).
Target: N = 1000, dt = 1 ms, one core, >= 2e6 agent-steps/s.

    python benchmarks/bench_large.py [--sizes 100 300 1000] [--horizon 1.0] [--repeats 3]
                                     [--disturbed]   # under paper-ecbf's disturbance

Threads: ``--threads T`` runs each size on one thread and on T (sim.crew), interleaved,
and prints both rates and their ratio (target at N = 1000 and 10 000: >= 1.7x on 2 cores),
after checking that the two runs' logs are equal; beside it, measured in the same repeats,
what the machine gave T threads of independent work (a shared or hyperthreaded host gives
less than T: the crew's ratio is read against it).

Peak memory: ``--memory N --horizons 10 100 [--dt 0.01]`` simulates the lattice
of N followers with the result streamed to disk (``simulate(stream=True)``, log every 0.1 s;
the plant step does not change what is held, only the time it takes; ``--radius 0``: the
swarm-1000 maneuver widened for N instead of the lattice, which keeps its spacing),
each horizon in a fresh process, and prints the process's peak resident memory beside
what the in-memory result would take: streamed, the peak must not grow with the horizon.
"""

from __future__ import annotations

import argparse
import math
import threading
import time

import numba as nb
import numpy as np

import safehull
from safehull.config.schema import ScenarioConfig
from safehull.scenario.build import build_scenario
from safehull.sim.drive import run_engine

SPACING = 2.5


#: paper-ecbf's disturbance (two sinusoids a follower and axis, phases per follower).
PAPER_DISTURBANCE = {
    "constant": [0.0, 0.0, -0.15],
    "follower_phase_step": [1.3, 2.1, 0.7],
    "follower_phase_offset": [0.0, 1.0, 2.0],
    "sinusoids": [
        {"amplitude": [0.25, 0.25, 0.10], "frequency": [0.7, 0.5, 0.9], "phase_multiplier": 1.0},
        {"amplitude": [0.08, 0.08, 0.05], "frequency": [3.1, 2.3, 2.7], "phase_multiplier": 2.0},
    ],
}


def lattice_scenario(
    n: int, horizon: float, radius: float | None, dt: float = 0.001, disturbed: bool = False
):
    side = math.ceil(math.sqrt(n))
    cells = [(i % side, i // side) for i in range(n)]
    positions = [[SPACING * a, SPACING * b, 5.0] for a, b in cells]
    width = SPACING * (side - 1)
    half = 0.5 * width + SPACING
    center = [0.5 * width, 0.5 * width, 5.0]
    corners = [[-half, -half, 0.0], [half, -half, 0.0], [half, half, 0.0], [-half, half, 0.0]]
    index = {c: i for i, c in enumerate(cells)}
    edges = []
    for (a, b), i in index.items():
        for da, db in ((1, 0), (0, 1)):
            j = index.get((a + da, b + db))
            if j is not None:
                edges.append([i + 1, j + 1])
        if a in (0, side - 1) or b in (0, side - 1) or (a, b + 1) not in index:
            near = int(
                np.argmin(
                    [
                        np.hypot(a * SPACING - (c[0] + center[0]), b * SPACING - (c[1] + center[1]))
                        for c in corners
                    ]
                )
            )
            edges.append([n + 1 + near, i + 1])
    safety = {"safe_distance_m": 2.0, "alpha": 6.0}
    if radius is not None:
        safety |= {"sensing_radius_m": radius, "sensing_max_speed_m_s": 0.5}
    config = {
        "name": f"lattice-{n}",
        "time": {"horizon_s": horizon, "dt_s": dt, "log_dt_s": 0.1},
        "team": {"n_followers": n, "initial_position": positions},
        "graph": {"edges": edges, "mirror_follower_edges": True},
        "leaders": {
            "r_bar": 1.0,
            "center": center,
            "shape": corners,
            "maneuver": [
                {"kind": "velocity_ramp", "start": 0.0, "end": 2.0, "velocity": [0.3, 0.0, 0.0]}
            ],
        },  # fmt: skip
        "observers": {"fto_mode": "implicit", "fto_k2": 2.0},
        "safety": safety,
    }
    if disturbed:
        config["disturbance"] = PAPER_DISTURBANCE
    return build_scenario(ScenarioConfig.model_validate(config), allow_unsafe_start=True)


def engine_time(scenario, repeats: int, threads: int = 1) -> float:
    run_engine(scenario, threads=threads)  # compile (cached on disk after the first size)
    times = []
    for _ in range(repeats):
        began = time.perf_counter()
        run_engine(scenario, threads=threads)
        times.append(time.perf_counter() - began)
    return float(np.median(times))


@nb.njit(nogil=True, cache=True)
def _independent_work(values, iterations):
    total = 0.0
    for k in range(iterations):
        total = total * 0.9999999 + values[k % values.shape[0]]
    return total


def host_speedup(threads: int, iterations: int = 5_000_000) -> float:
    """What this machine gives ``threads`` threads of independent compiled work at once
    (each the same work, nothing shared): threads x the time of one alone / the time of all
    together; ``threads`` on an idle machine with as many free cores, less where the host
    shares its cores with other work or its virtual cores are one core's hyperthreads."""
    values = np.random.default_rng(0).random(1000)
    _independent_work(values, 10)  # compiled
    began = time.perf_counter()
    _independent_work(values, iterations)
    alone = time.perf_counter() - began
    workers = [threading.Thread(target=_independent_work, args=(values, iterations))
               for _ in range(threads)]  # fmt: skip
    began = time.perf_counter()
    for worker in workers:
        worker.start()
    for worker in workers:
        worker.join()
    return threads * alone / (time.perf_counter() - began)


def threads_report(sizes: list[int], horizon: float, radius: float, repeats: int,
                   threads: int, disturbed: bool) -> None:  # fmt: skip
    """Each size on one thread and on ``threads``, interleaved (medians of ``repeats``, and
    the fastest of each: on a shared machine the median mixes in the minutes when the host
    runs other work), the loop's own time (the setup, single-threaded Python, excluded),
    the results checked equal."""
    for n in sizes:
        sc = lattice_scenario(n, horizon, radius, disturbed=disturbed)
        one, many = run_engine(sc), run_engine(sc, threads=threads)  # compile, and compare
        if not all(np.array_equal(a, b) for a, b in zip(one.log, many.log, strict=True)):
            raise SystemExit(f"N = {n}: the run on {threads} threads differs from one thread's")
        times, host = {1: [], threads: []}, []
        for _ in range(repeats):
            host.append(host_speedup(threads))
            # The loop's own time in one call (wall_time_s, chunks=1): neither the setup nor
            # the calls from Python between run_engine's 50 progress chunks (each unboxes
            # the loop's arrays), which in a run this short are a large share of its time.
            for count in times:
                times[count].append(run_engine(sc, threads=count, chunks=1).wall_time_s)
        t1, tn = (float(np.median(times[c])) for c in (1, threads))
        fastest = min(times[1]) / min(times[threads])
        steps = sc.steps
        print(f"N = {n:6d}: one thread {n * steps / t1:.3g} agent-steps/s "
              f"({t1 / steps * 1e6:.1f} us/step), {threads} threads {n * steps / tn:.3g} "
              f"({tn / steps * 1e6:.1f} us/step): {t1 / tn:.2f}x at the median, "
              f"{fastest:.2f}x fastest against fastest, the same log", flush=True)  # fmt: skip
        print(f"           the host gave {threads} threads of independent work "
              f"{np.median(host):.2f}x at the median ({min(host):.2f}-{max(host):.2f}x) in the "
              f"same minutes: the crew had {t1 / tn / np.median(host):.0%} of it",
              flush=True)  # fmt: skip


def swarm_scenario(n: int, horizon: float, dt: float):
    """swarm-1000's maneuver for n followers: its lattice (3 m apart) and its leaders'
    bipyramid widened by sqrt(n / 1000), barycentric leader weights (the team keeps its
    spacing, so the cost per step stays that of the start)."""
    cfg = safehull.load_scenario("swarm-1000").config.model_dump(exclude_none=True)
    grow = math.sqrt(n / 1000)
    cfg["team"]["n_followers"] = n
    cfg["time"].update(horizon_s=horizon, dt_s=dt, control_dt_s=max(dt, 0.01))
    cfg["leaders"]["shape"] = [[a * grow, b * grow, c] for a, b, c in cfg["leaders"]["shape"]]
    for move in cfg["leaders"]["maneuver"]:
        if move["kind"] == "morph":
            move["shape"] = [[a * grow, b * grow, c] for a, b, c in move["shape"]]
    return build_scenario(ScenarioConfig.model_validate(cfg))


def memory_child(n: int, horizon: float, radius: float, folder: str, dt: float) -> None:
    """In a fresh process: one streamed run; prints a JSON line with its peak memory."""
    import json
    import resource

    from safehull.run import result_bytes, simulate

    sc = swarm_scenario(n, horizon, dt) if radius <= 0 else lattice_scenario(n, horizon, radius, dt)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    began = time.perf_counter()
    result = simulate(sc, stream=True, stream_dir=folder, threads=1)  # as the README row
    wall = time.perf_counter() - began
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    print(json.dumps({
        "n": n, "horizon_s": horizon, "wall_s": wall, "peak_rss_mib": peak / 1024,
        "rss_before_run_mib": before / 1024, "in_memory_result_mib": result_bytes(sc) / 2**20,
        "file_mib": result.streamed_file.stat().st_size / 2**20,
        "status": result.metrics["status"], "samples": int(len(result["t"])),
        "engine_s": result.metrics["wall_time_s"],
    }))  # fmt: skip


def memory_report(n: int, horizons: list[float], radius: float, dt: float) -> None:
    import json
    import subprocess
    import sys
    import tempfile

    rows = []
    with tempfile.TemporaryDirectory() as folder:
        # A first short run compiles (or loads) the loop, whose compilation would
        # otherwise be the peak of the first horizon (~1.4 GB).
        subprocess.run([sys.executable, __file__, "--memory-child", "100", "0.1", str(radius),
                        folder, str(dt)], capture_output=True, check=True)  # fmt: skip
        for horizon in horizons:
            out = subprocess.run(
                [sys.executable, __file__, "--memory-child", str(n), str(horizon), str(radius),
                 folder, str(dt)], capture_output=True, text=True, check=True,
            ).stdout.strip().splitlines()[-1]  # fmt: skip
            row = json.loads(out)
            rows.append(row)
            print(f"N = {n}, horizon {horizon:g} s ({row['samples']} samples): peak RSS "
                  f"{row['peak_rss_mib']:.0f} MiB (before the run {row['rss_before_run_mib']:.0f}"
                  f" MiB), in-memory result would be {row['in_memory_result_mib']:.0f} MiB, "
                  f"file {row['file_mib']:.0f} MiB, wall {row['wall_s']:.0f} s (engine "
                  f"{row['engine_s']:.0f} s), {row['status']}", flush=True)  # fmt: skip
    if len(rows) >= 2:
        growth = rows[-1]["peak_rss_mib"] / rows[0]["peak_rss_mib"]
        print(
            f"peak RSS ratio {horizons[-1]:g} s / {horizons[0]:g} s: {growth:.2f} "
            f"(the result grew {rows[-1]['samples'] / rows[0]['samples']:.1f}x)"
        )


def main() -> None:
    import sys

    if len(sys.argv) > 1 and sys.argv[1] == "--memory-child":
        n, horizon, radius, folder, dt = sys.argv[2:7]
        memory_child(int(n), float(horizon), float(radius), folder, float(dt))
        return
    parser = argparse.ArgumentParser()
    parser.add_argument("--sizes", type=int, nargs="+", default=[100, 300, 1000])
    parser.add_argument("--horizon", type=float, default=1.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--radius", type=float, default=3.6)
    parser.add_argument("--all-pairs-up-to", type=int, default=300)
    parser.add_argument("--memory", type=int, metavar="N", help="peak memory of N followers")
    parser.add_argument("--horizons", type=float, nargs="+", default=[10.0, 100.0])
    parser.add_argument("--dt", type=float, default=0.001, help="plant step (--memory), s")
    parser.add_argument("--disturbed", action="store_true",
                        help="under paper-ecbf's disturbance (2 sinusoids)")  # fmt: skip
    parser.add_argument("--threads", type=int, metavar="T",
                        help="each size on one thread and on T, interleaved")  # fmt: skip
    args = parser.parse_args()
    if args.memory:
        memory_report(args.memory, args.horizons, args.radius, args.dt)
        return
    if args.threads:
        threads_report(args.sizes, args.horizon, args.radius, args.repeats, args.threads,
                       args.disturbed)  # fmt: skip
        return
    rows = []
    for n in args.sizes:
        sc = lattice_scenario(n, args.horizon, args.radius, disturbed=args.disturbed)
        t_radius = engine_time(sc, args.repeats)
        steps = sc.steps
        t_pairs = None
        if n <= args.all_pairs_up_to:
            all_pairs = lattice_scenario(n, args.horizon, None, disturbed=args.disturbed)
            t_pairs = engine_time(all_pairs, args.repeats)
        rows.append((n, steps, t_radius, t_pairs))
        rate = n * steps / t_radius
        ratio = f"{t_pairs / t_radius:.2f}x" if t_pairs else "-"
        print(f"N = {n:6d}: {steps} steps, radius {t_radius:.3f} s "
              f"({rate:.3g} agent-steps/s, {t_radius / steps * 1e6:.1f} us/step), "
              f"all pairs {'-' if t_pairs is None else f'{t_pairs:.3f} s'} "
              f"(all pairs / radius {ratio})", flush=True)  # fmt: skip
    if len(rows) >= 2:
        n = np.array([r[0] for r in rows], float)
        per_step = np.array([r[2] / r[1] for r in rows])
        slope = np.polyfit(np.log(n), np.log(per_step), 1)[0]
        print(f"cost per step ~ N^{slope:.2f} over N = {int(n[0])}..{int(n[-1])} (goal <= 1.1)")


if __name__ == "__main__":
    main()
