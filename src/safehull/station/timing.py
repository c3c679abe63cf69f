"""The station's hold on time while a mission flies: the garbage collector frozen, real-time
scheduling and processor affinity where asked and permitted, each undone afterwards.

An operator's laptop is rarely idle: with a browser and a build beside it a normal-priority
process waits for the scheduler, and CPython's cyclic garbage collector, left on, pauses the
tick for milliseconds when it runs. The tick allocates only short-lived arrays (freed by
reference counting), so freezing the collector for the mission loses nothing; it is collected
once before anything is armed (:func:`collect_before_arming`) and runs again after.

``realtime_priority`` asks for SCHED_FIFO (``os.sched_setscheduler``): permitted to root, to a
process with CAP_SYS_NICE (``setcap cap_sys_nice+ep $(readlink -f $(which python3))``) or
under an ``rtprio`` limit (``/etc/security/limits.conf``: ``@realtime - rtprio 99``). The
station sleeps in ``select`` between ticks, so it does not starve the machine. Refused, it
says so (an event) and flies at normal priority.
"""

from __future__ import annotations

import gc
import os
from collections.abc import Callable
from contextlib import contextmanager


def collect_before_arming(cfg) -> None:
    """One full collection while nothing is armed, if the mission is to fly with the
    collector frozen (a process that compiled much can hold seconds of collecting: done
    once vehicles stream in OFFBOARD it would starve them of setpoints past COM_OF_LOSS_T)."""
    if cfg.gc_frozen:
        gc.collect()


@contextmanager
def mission_timing(cfg, say: Callable[[str], None]):
    """While the block runs: ``cfg.gc_frozen``, ``cfg.realtime_priority``,
    ``cfg.cpu_affinity`` (a VehiclesConfig), each reported through ``say(text)``."""
    undo = []
    if cfg.cpu_affinity:
        try:
            before = os.sched_getaffinity(0)
            os.sched_setaffinity(0, set(cfg.cpu_affinity))
            undo.append(lambda: os.sched_setaffinity(0, before))
            say(f"running on cores {sorted(cfg.cpu_affinity)}")
        except (OSError, AttributeError) as exc:
            say(f"cpu_affinity {cfg.cpu_affinity} refused: {exc}")
    if cfg.realtime_priority is not None:
        try:
            policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(cfg.realtime_priority))
            undo.append(lambda: os.sched_setscheduler(0, policy, param))
            say(f"real-time priority {cfg.realtime_priority} (SCHED_FIFO)")
        except (OSError, AttributeError) as exc:
            say(f"real-time priority refused ({exc}): needs root, CAP_SYS_NICE or an rtprio "
                "limit; flying at normal priority")  # fmt: skip
    if cfg.gc_frozen:  # no collection here: it can take seconds in a large process (see
        gc.freeze()  # collect_before_arming), and the vehicles are in OFFBOARD by now
        gc.disable()
        undo.append(lambda: (gc.enable(), gc.unfreeze()))
    try:
        yield
    finally:
        for step in reversed(undo):
            step()
