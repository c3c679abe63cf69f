"""Driving the compiled loop over a run: chunks (progress, Ctrl-C), compilation, streaming the
log to a sink."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable

import numpy as np

from safehull.sim.assemble import setup
from safehull.sim.counters import (
    INTERRUPTED,
    N_COUNTERS,
    OK,
)
from safehull.sim.crew import CrewThreads, compile_crew, make_crew, run_steps_crewed
from safehull.sim.loop import run_steps
from safehull.sim.recorder import (
    SimLog,
    clear_log,
    truncate_log,
)
from safehull.sim.state import EngineRun, kept_samples, stream_buffer_samples


def run_engine(
    scenario,
    chunks: int = 50,
    progress: Callable[[float], None] | None = None,
    on_compile: Callable[[], None] | None = None,
    sink: Callable[[SimLog, int], None] | None = None,
    buffer_samples: int | None = None,
    threads: int = 1,
) -> EngineRun:
    """Run a scenario through the compiled loop.

    Parameters
    ----------
    scenario : Scenario
    chunks : int
        The loop is called at least this many times (each a compiled range of steps), so
        that ``progress(fraction)`` can report; Python does no per-step work.
    on_compile : callable, optional
        Called before the first (compiling) call when no compiled code is cached.
    sink : callable(log, first_sample), optional
        Stream the log instead of holding it: the loop writes into a buffer of
        ``buffer_samples`` samples (default :func:`stream_buffer_samples`), and after each
        chunk ``sink`` receives the rows filled (a view, valid only during the call) and
        the index of their first sample. Memory then stays bounded by the buffer.
    threads : int
        Threads that share each control period's laws (sim.crew; at most one per
        follower): the same result, bit for bit, as one thread.

    Returns
    -------
    EngineRun (``log`` None when streamed)
    """
    from safehull._numba_cache import first_compilation, has_cached_function

    if scenario.plant == "rotorpy":
        raise ValueError(
            "a RotorPy scenario runs in lock-step: use safehull.sim.rotorpy_peer.run_peer"
        )
    total = scenario.log_samples
    per = max(1, int(buffer_samples or stream_buffer_samples(scenario.n_followers)))
    clock, plant, world, team, state, log = setup(scenario, None if sink is None else
                                                  min(per, total))  # fmt: skip
    steps = clock.steps
    if sink is None:
        chunks = max(1, chunks, steps // 20000)  # Ctrl-C is seen between two chunks
        bounds = np.linspace(0, steps + 1, chunks + 1).round().astype(np.int64)
    else:
        # Chunks of whole buffers (a buffer's samples, or fewer steps for Ctrl-C and
        # progress), so that a chunk never writes past its buffer.
        span = per * clock.log_every
        step_chunk = max(1, min(span, -(-(steps + 1) // max(1, chunks)), 20000))
        edges = {0, steps + 1}
        edges.update(range(0, steps + 1, span))
        edges.update(range(0, steps + 1, step_chunk))
        bounds = np.array(sorted(edges), dtype=np.int64)
    threads = max(1, min(int(threads), scenario.n_followers))
    crew = None if threads == 1 else make_crew(plant, world, team, N_COUNTERS, threads)
    loop_name = "run_steps" if crew is None else "run_steps_crewed"
    cached = has_cached_function("loop" if crew is None else "crew", loop_name)
    if on_compile is not None and not cached:
        on_compile()
    t0 = time.perf_counter()
    with first_compilation(loop_name, cached):
        if crew is None:
            run_steps(0, 0, clock, plant, world, team, state, log)
        else:
            compile_crew(clock, plant, world, team, state, log, crew)
    compile_time = time.perf_counter() - t0
    if crew is None:
        threads_running = contextlib.nullcontext()
    else:
        threads_running = CrewThreads(crew, clock, plant, world, team, state, log)

    def advance(k0: int, k1: int, clock):
        if crew is None:
            return run_steps(k0, k1, clock, plant, world, team, state, log)
        return run_steps_crewed(k0, k1, clock, plant, world, team, state, log, crew)

    code, k_reached, wall, flushed = OK, 0, 0.0, 0
    with threads_running:
        try:
            for k0, k1 in zip(bounds[:-1], bounds[1:], strict=True):
                if k1 <= k0:
                    continue
                base = 0 if sink is None else flushed
                t0 = time.perf_counter()
                code, k_reached = advance(int(k0), int(k1), clock._replace(log_base=base))
                wall += time.perf_counter() - t0
                if sink is not None:
                    done = min(total, (min(int(k_reached), steps + 1) - 1) // clock.log_every + 1)
                    if code != OK or done - flushed == log.t.shape[0] or done == total:
                        flushed = _flush(sink, log, flushed, done)
                if progress is not None:
                    progress(min(1.0, k1 / (steps + 1)))
                if code != OK:
                    break
        except KeyboardInterrupt:
            # Raised between chunks (compiled code does not see signals): the chunk before
            # it finished, so the state and the log up to k_reached are consistent.
            code = INTERRUPTED
            if sink is not None:
                done = min(total, (k_reached - 1) // clock.log_every + 1 if k_reached > 0 else 0)
                flushed = _flush(sink, log, flushed, done)
    if sink is not None:
        return EngineRun(None, state, int(code), int(min(k_reached, steps)), wall,
                         compile_time, flushed)  # fmt: skip
    kept = kept_samples(log, k_reached, clock.log_every) if code != OK else total
    if code != OK:
        log = truncate_log(log, kept)
    return EngineRun(log, state, int(code), int(min(k_reached, steps)), wall, compile_time,
                     kept)  # fmt: skip


def _flush(sink, log: SimLog, flushed: int, done: int) -> int:
    """Hand the buffer's rows of samples flushed..done - 1 to the sink and clear it."""
    if done > flushed:
        sink(truncate_log(log, done - flushed), flushed)
        clear_log(log)
    return max(flushed, done)
