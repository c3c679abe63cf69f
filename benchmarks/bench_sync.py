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
from numba.extending import intrinsic

pthread_barrier_wait = types.ExternalFunction("pthread_barrier_wait", types.int32(types.voidptr))
sched_yield = types.ExternalFunction("sched_yield", types.int32())

#: Spins before a waiting thread yields its core (a few microseconds at this machine's rate).
SPINS_BEFORE_YIELD = 2000
#: int64 slots of the spin barrier: its arrival count and its sense on separate cache lines.
COUNT, SENSE = 0, 8


@intrinsic
def _atomic_add(typingctx, array, index, value):
    def codegen(context, builder, signature, args):
        data = context.make_array(signature.args[0])(context, builder, args[0]).data
        return builder.atomic_rmw("add", builder.gep(data, [args[1]]), args[2], "seq_cst")

    return types.int64(array, index, value), codegen


@intrinsic
def _atomic_load(typingctx, array, index):
    def codegen(context, builder, signature, args):
        data = context.make_array(signature.args[0])(context, builder, args[0]).data
        return builder.load_atomic(builder.gep(data, [args[1]]), "acquire", 8)

    return types.int64(array, index), codegen


@intrinsic
def _atomic_store(typingctx, array, index, value):
    def codegen(context, builder, signature, args):
        data = context.make_array(signature.args[0])(context, builder, args[0]).data
        builder.store_atomic(args[2], builder.gep(data, [args[1]]), "release", 8)
        return context.get_dummy_value()

    return types.void(array, index, value), codegen


@nb.njit(cache=True, nogil=True, _nrt=False)
def spin_barriers(state, threads, rounds, arrivals, worker):
    """``rounds`` spin-barrier crossings; the last thread to arrive turns the sense."""
    sense = 0
    for _ in range(rounds):
        sense = 1 - sense
        if _atomic_add(state, COUNT, 1) == threads - 1:
            _atomic_store(state, COUNT, 0)
            _atomic_store(state, SENSE, sense)
        else:
            spins = 0
            while _atomic_load(state, SENSE) != sense:
                spins += 1
                if spins > SPINS_BEFORE_YIELD:
                    sched_yield()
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
        state = np.zeros(16, dtype=np.int64)
        target, args = spin_barriers, (state, threads, rounds, arrivals)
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
