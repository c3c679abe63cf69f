"""A barrier for the threads of one run (compiled code, no reference counting).

The threads of a run meet at least twice a control period (the broadcast read by every
law; the laws' outcomes kept in follower order), a few microseconds apart at N = 1000, so
the barrier must cost far less than that: a sense-reversing barrier on LLVM atomics,
spinning, then yielding its core (``sched_yield``) after a while so that more threads than
cores still make progress, and after a longer while (a wait far longer than a period's,
as while the calling thread writes a streamed chunk or runs Python between two chunks of
steps) sleeping in the kernel on the sense (a Linux futex), so that a waiting thread
stops taking a core from the rest of the machine. POSIX's ``pthread_barrier_wait``, which
always sleeps, cost 31 us a crossing on this project's 2-core machine against 0.11 us for
this one (``benchmarks/bench_sync.py``).

State: an int64 array of :data:`STATE_SIZE` slots, shared by the threads (the arrival
count, the sense, and the sleepers with the sleeps so far, on separate cache lines), and
one int64 sense per thread, kept by it.
"""

from __future__ import annotations

import platform
import sys

import numba as nb
import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

sched_yield = types.ExternalFunction("sched_yield", types.int32())
# syscall(2) is variadic; every argument here is an integer or a pointer in a register,
# where the variadic and the plain calling conventions agree (x86-64, AArch64 Linux). The
# futex calls' unused pointers (timeout, second word) are passed as the integer 0 (NULL).
syscall = types.ExternalFunction(
    "syscall",
    types.int64(types.int64, types.voidptr, types.int64, types.int64, types.int64,
                types.int64, types.int64),
)  # fmt: skip

#: Spins before a waiting thread yields its core (some microseconds).
SPINS_BEFORE_YIELD = 2000
#: Nanoseconds of yielding after those before it sleeps on the futex: whatever the load
#: (a yield to a busy core's other task can take a whole time slice), a wait of more than
#: this sleeps, and the crossings of a period (microseconds apart) never do.
YIELDING_NS_BEFORE_SLEEP = 200_000
#: clock_gettime(2)'s monotonic clock on Linux.
CLOCK_MONOTONIC = 1
#: Slots of the shared state: the arrival count, the sense, and on a third cache line the
#: threads asleep on the sense now (its waker's cue) beside the sleeps so far (what the
#: tests read); each line 64 bytes from the next.
COUNT, SENSE, SLEEPERS, SLEEPS, STATE_SIZE = 0, 8, 16, 17, 24
#: futex(2) on this machine: its system call number (0: none; the waiter only yields), and
#: the private wait and wake operations (the barrier's threads share one process).
FUTEX_SYSCALL = {"x86_64": 202, "aarch64": 98}.get(platform.machine(), 0)
if not sys.platform.startswith("linux") or sys.byteorder != "little":
    # (the futex word is the low half of the int64 sense: little-endian only)
    FUTEX_SYSCALL = 0
FUTEX_WAIT_PRIVATE, FUTEX_WAKE_PRIVATE = 0 | 128, 1 | 128
#: Wake every sleeper (INT_MAX).
WAKE_ALL = 2**31 - 1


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


@intrinsic
def atomic_exchange(typingctx, array, index, value):
    """array[index] = value, atomically (sequentially consistent, as :func:`atomic_add`)."""

    def codegen(context, builder, signature, args):
        data = context.make_array(signature.args[0])(context, builder, args[0]).data
        builder.atomic_rmw("xchg", builder.gep(data, [args[1]]), args[2], "seq_cst")
        return context.get_dummy_value()

    return types.void(array, index, value), codegen


@intrinsic
def slot_address(typingctx, array, index):
    """The address of array[index] (for the kernel's futex calls)."""

    def codegen(context, builder, signature, args):
        data = context.make_array(signature.args[0])(context, builder, args[0]).data
        return builder.bitcast(builder.gep(data, [args[1]]), ir.IntType(8).as_pointer())

    return types.voidptr(array, index), codegen


@intrinsic
def monotonic_ns(typingctx):
    """The monotonic clock in nanoseconds (clock_gettime, a struct timespec of two int64 on
    the stack)."""

    def codegen(context, builder, signature, args):
        i32, i64 = ir.IntType(32), ir.IntType(64)
        spec = cgutils.alloca_once(builder, i64, size=2)
        clock = cgutils.get_or_insert_function(
            builder.module, ir.FunctionType(i32, [i32, i64.as_pointer()]), "clock_gettime"
        )
        builder.call(clock, [ir.Constant(i32, CLOCK_MONOTONIC), spec])
        seconds = builder.load(spec)
        nanoseconds = builder.load(builder.gep(spec, [ir.Constant(i32, 1)]))
        return builder.add(builder.mul(seconds, ir.Constant(i64, 10**9)), nanoseconds)

    return types.int64(), codegen


@nb.njit(cache=True, nogil=True, inline="always")
def sleep_unless_released(state, sense):
    """Sleep in the kernel until the sense is ``sense`` (or a spurious wake-up).

    Counted among the sleepers first and the sense read after, both sequentially
    consistent, against the last arrival's sense written first and the sleepers read
    after: either this thread sees the new sense and does not sleep, or the last arrival
    sees it counted and wakes it. The kernel sleeps only while the futex word (the sense's
    low half) still holds the old sense, so a release between the read and the sleep
    returns at once."""
    atomic_add(state, SLEEPERS, 1)
    if atomic_add(state, SENSE, 0) != sense:  # a read in the same total order as the add
        atomic_add(state, SLEEPS, 1)
        syscall(FUTEX_SYSCALL, slot_address(state, SENSE), FUTEX_WAIT_PRIVATE, 1 - sense, 0, 0, 0)
    atomic_add(state, SLEEPERS, -1)


@nb.njit(cache=True, nogil=True, inline="always")
def barrier_wait(state, threads, senses, me):
    """Wait until all ``threads`` threads have called it (thread ``me`` keeps its sense in
    ``senses[me]``). What a thread wrote before it is seen by every thread after it."""
    sense = 1 - senses[me]
    senses[me] = sense
    if atomic_add(state, COUNT, 1) == threads - 1:
        atomic_store(state, COUNT, 0)
        atomic_exchange(state, SENSE, sense)
        # (the sleepers read as an atomic add of 0: in one total order with the exchange)
        if FUTEX_SYSCALL != 0 and atomic_add(state, SLEEPERS, 0) > 0:
            syscall(
                FUTEX_SYSCALL, slot_address(state, SENSE), FUTEX_WAKE_PRIVATE, WAKE_ALL, 0, 0, 0
            )
        return
    spins, yielding_since = 0, np.int64(-1)
    while atomic_load(state, SENSE) != sense:
        spins += 1
        if spins <= SPINS_BEFORE_YIELD:
            continue
        if FUTEX_SYSCALL != 0:
            now = monotonic_ns()
            if yielding_since < 0:
                yielding_since = now
            elif now - yielding_since > YIELDING_NS_BEFORE_SLEEP:
                sleep_unless_released(state, sense)
                continue
        sched_yield()
