"""What one run on several cores would pay to keep its threads in step: the cost of one
barrier between threads of compiled code on this machine, beside the loop's own step.

A team tick split over threads must meet at least twice a plant step (the broadcast read
by every law; the positions of every follower read by the pair metrics before any plant
moves) and once more for what is kept in follower order (the event table, the counters).
So a step of s seconds on one core takes at best s / T + k b on T threads (k barriers of
b seconds each), a speed-up of at most s / (s / T + k b), whatever is parallel.

Prints, medians of repeats, in one run:

1. b for two barriers threads of numba code can use without reference counting:
   POSIX's ``pthread_barrier_wait`` (sleeps in the kernel) and a sense-reversing spin
   barrier on LLVM atomics (yields after a while, so that more threads than cores still
   progress), with T = 2 and T = cores + 1;
2. s, the loop's step at N = 1000 and N = 10 000 (bench_large's lattice, control every
   step, one core);
3. the bound on the speed-up for T = cores and k = 2, 3, against the target 1.7x.

    python benchmarks/bench_sync.py [--barriers 20000] [--repeats 3] [--sizes 1000 10000]
"""

from __future__ import annotations

import argparse
import ctypes
import os
import statistics
import threading
import time

import numba as nb
import numpy as np
from bench_large import engine_time, lattice_scenario
from numba import types

from safehull.sim.barrier import barrier_wait, make_barrier_state

pthread_barrier_wait = types.ExternalFunction("pthread_barrier_wait", types.int32(types.voidptr))


@nb.njit(cache=True, nogil=True, _nrt=False)
def spin_barriers(state, threads, senses, rounds, arrivals, worker):
    """``rounds`` crossings of the run's own spin barrier (sim.barrier; ``senses`` (T,)
    int64, each thread its own slot)."""
    for _ in range(rounds):
        barrier_wait(state, threads, senses, worker)
        arrivals[worker] += 1


@nb.njit(cache=True, nogil=True, _nrt=False)
def pthread_barriers(barrier, rounds, arrivals, worker):
    """``rounds`` crossings of the POSIX barrier at ``barrier``'s memory."""
    for _ in range(rounds):
        pthread_barrier_wait(barrier.ctypes)
        arrivals[worker] += 1


def barrier_cost(kind: str, threads: int, rounds: int) -> float:
    """Seconds per crossing of ``rounds`` barriers by ``threads`` threads."""
    arrivals = np.zeros(threads, dtype=np.int64)
    if kind == "spin":
        state, senses = make_barrier_state(), np.zeros(threads, dtype=np.int64)
        target, args = spin_barriers, (state, threads, senses, rounds, arrivals)
    else:
        state = np.zeros(32, dtype=np.int64)  # room for a pthread_barrier_t (32 bytes, glibc)
        libc = ctypes.CDLL(None)
        if libc.pthread_barrier_init(ctypes.c_void_p(state.ctypes.data), None, threads) != 0:
            raise OSError("pthread_barrier_init failed")
        target, args = pthread_barriers, (state, rounds, arrivals)
    others = [threading.Thread(target=target, args=(*args, w)) for w in range(1, threads)]
    began = time.perf_counter()
    for thread in others:
        thread.start()
    target(*args, 0)
    for thread in others:
        thread.join()
    elapsed = time.perf_counter() - began
    if not (arrivals == rounds).all():
        raise RuntimeError(f"a barrier lost a thread: {arrivals}")
    return elapsed / rounds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--barriers", type=int, default=20000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000])
    args = parser.parse_args()
    cores = len(os.sched_getaffinity(0))
    for kind in ("spin", "pthread"):  # compile both first
        barrier_cost(kind, 2, 10)
    print(f"barrier cost on {cores} cores, median of {args.repeats} x {args.barriers} crossings")
    cost = {}
    for kind in ("spin", "pthread"):
        for threads in sorted({2, cores, cores + 1}):
            runs = [barrier_cost(kind, threads, args.barriers) for _ in range(args.repeats)]
            cost[kind, threads] = statistics.median(runs)
            print(f"  {kind:8s} T = {threads}: {cost[kind, threads] * 1e6:7.2f} us per barrier")
    b = cost["spin", cores]
    print(f"\nthe loop's step on one core and the bound s / (s / {cores} + k b), b = spin's")
    for n in args.sizes:
        scenario = lattice_scenario(n, horizon=0.2, radius=3.6)
        s = engine_time(scenario, args.repeats) / scenario.steps
        bounds = ", ".join(f"k = {k}: {s / (s / cores + k * b):.2f}x" for k in (2, 3))
        print(f"  N = {n:6d}: s = {s * 1e6:8.1f} us a step; at most {bounds} (target 1.7x)")


if __name__ == "__main__":
    main()
