"""A barrier for the threads of one run (compiled code, no reference counting).

The threads of a run meet at least twice a control period (the broadcast read by every
law; the laws' outcomes kept in follower order), a few microseconds apart at N = 1000, so
the barrier must cost far less than that: a sense-reversing barrier on LLVM atomics,
spinning, then yielding its core (``sched_yield``) after a while so that more threads than
cores still make progress. POSIX's ``pthread_barrier_wait``, which sleeps in the kernel,
cost 31 us a crossing on this project's 2-core machine against 0.11 us for this one
(``benchmarks/bench_sync.py``).

State: an int64 array of :data:`STATE_SIZE` slots, shared by the threads (the arrival
count and the sense on separate cache lines), and one int64 sense per thread, kept by it.
"""

from __future__ import annotations

import numba as nb
import numpy as np
from numba import types
from numba.extending import intrinsic

sched_yield = types.ExternalFunction("sched_yield", types.int32())

#: Spins before a waiting thread yields its core (some microseconds).
SPINS_BEFORE_YIELD = 2000
#: Slots of the shared state: the arrival count and the sense, 64 bytes apart.
COUNT, SENSE, STATE_SIZE = 0, 8, 16


def make_barrier_state() -> np.ndarray:
    return np.zeros(STATE_SIZE, dtype=np.int64)


@intrinsic
def atomic_add(typingctx, array, index, value):
    """array[index] += value, atomically (sequentially consistent); returns the old value."""

    def codegen(context, builder, signature, args):
        data = context.make_array(signature.args[0])(context, builder, args[0]).data
        return builder.atomic_rmw("add", builder.gep(data, [args[1]]), args[2], "seq_cst")

    return types.int64(array, index, value), codegen


@intrinsic
def atomic_load(typingctx, array, index):
    """array[index], read with acquire ordering (nothing after it is read before it)."""

    def codegen(context, builder, signature, args):
        data = context.make_array(signature.args[0])(context, builder, args[0]).data
        return builder.load_atomic(builder.gep(data, [args[1]]), "acquire", 8)

    return types.int64(array, index), codegen


@intrinsic
def atomic_store(typingctx, array, index, value):
    """array[index] = value with release ordering (everything before it is seen first)."""

    def codegen(context, builder, signature, args):
        data = context.make_array(signature.args[0])(context, builder, args[0]).data
        builder.store_atomic(args[2], builder.gep(data, [args[1]]), "release", 8)
        return context.get_dummy_value()

    return types.void(array, index, value), codegen


@nb.njit(cache=True, nogil=True, inline="always")
def barrier_wait(state, threads, senses, me):
    """Wait until all ``threads`` threads have called it (thread ``me`` keeps its sense in
    ``senses[me]``). What a thread wrote before it is seen by every thread after it."""
    sense = 1 - senses[me]
    senses[me] = sense
    if atomic_add(state, COUNT, 1) == threads - 1:
        atomic_store(state, COUNT, 0)
        atomic_store(state, SENSE, sense)
        return
    spins = 0
    while atomic_load(state, SENSE) != sense:
        spins += 1
        if spins > SPINS_BEFORE_YIELD:
            sched_yield()
