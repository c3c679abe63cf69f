"""The crew's barrier (sim.barrier): after each crossing every thread sees what every other
wrote before it, over many crossings, with more threads than cores and with waits long
enough for the waiters to sleep in the kernel; a thread kept waiting sleeps instead of
taking its core."""

from __future__ import annotations

import threading
import time

import numba as nb
import numpy as np
import pytest

from safehull.sim.barrier import (
    FUTEX_SYSCALL,
    SLEEPERS,
    SLEEPS,
    barrier_wait,
    make_barrier_state,
)


@nb.njit(nogil=True)
def _busy(work, iterations):
    for k in range(iterations):
        work[0] = work[0] * 0.999999 + 1e-9 * k


@nb.njit(nogil=True)
def _publish_and_check(state, threads, senses, me, slots, rounds, mismatches, late, work):
    for r in range(1, rounds + 1):
        if late > 0 and me == 0 and r % late == 0:
            _busy(work, 3_000_000)  # a few ms: long enough for the others to sleep
        slots[me] = r
        barrier_wait(state, threads, senses, me)
        for w in range(threads):
            if slots[w] != r:
                mismatches[me] += 1
        barrier_wait(state, threads, senses, me)


@pytest.mark.parametrize("threads, late", [(2, 0), (3, 0), (5, 0), (2, 50), (3, 50)])
def test_every_thread_sees_every_write_made_before_the_barrier(threads, late):
    """``late``: every late-th round thread 0 arrives milliseconds late (the others sleep)."""
    state, senses = make_barrier_state(), np.zeros(threads, dtype=np.int64)
    slots = np.zeros(threads, dtype=np.int64)
    mismatches = np.zeros(threads, dtype=np.int64)
    rounds = 3000 if late == 0 else 500
    args = (state, threads, senses)
    work = np.ones(1)
    workers = [
        threading.Thread(
            target=_publish_and_check, args=(*args, w, slots, rounds, mismatches, late, work)
        )  # fmt: skip
        for w in range(1, threads)
    ]
    for worker in workers:
        worker.start()
    _publish_and_check(*args, 0, slots, rounds, mismatches, late, work)
    for worker in workers:
        worker.join()
    assert (slots == rounds).all()
    assert mismatches.sum() == 0
    assert state[SLEEPERS] == 0  # every sleeper woke and left
    if late > 0 and FUTEX_SYSCALL != 0:
        assert state[SLEEPS] > 0  # the late rounds were crossed by threads that slept


@nb.njit(nogil=True)
def _cross(state, threads, senses, me):
    barrier_wait(state, threads, senses, me)


@pytest.mark.skipif(FUTEX_SYSCALL == 0, reason="no futex here: a waiter only yields")
def test_a_thread_kept_waiting_sleeps_instead_of_taking_its_core():
    _cross(make_barrier_state(), 1, np.zeros(1, dtype=np.int64), 0)  # compiled before timing
    state, senses = make_barrier_state(), np.zeros(2, dtype=np.int64)
    waiting, used = threading.Event(), []

    def waiter():
        began = time.thread_time()
        waiting.set()
        _cross(state, 2, senses, 1)
        used.append(time.thread_time() - began)

    thread = threading.Thread(target=waiter)
    thread.start()
    waiting.wait()
    held = time.perf_counter()
    time.sleep(0.5)
    _cross(state, 2, senses, 0)
    thread.join()
    held = time.perf_counter() - held
    # Spinning or yielding on an idle core would use about all of it; a busy machine only
    # lowers the waiter's share.
    assert state[SLEEPS] >= 1 and state[SLEEPERS] == 0
    assert used[0] < 0.25 * held
