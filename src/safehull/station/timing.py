"""The station's hold on time while a mission flies: the garbage collector frozen, a short
scheduler slice, real-time scheduling and processor affinity where asked and permitted, each
undone afterwards.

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

``scheduler_slice_us`` needs no privilege: Linux's EEVDF scheduler (6.12 and later) lets a
normal-priority process ask for a shorter slice (``sched_setattr``'s ``sched_runtime``, 0.1 to
100 ms; 0.7-3 ms by default). Its share of the processor is unchanged (its weight is its nice
value's); what changes is its virtual deadline, earlier by the shorter slice, so that when its
tick is due it preempts a busy process at once instead of waiting out that process's slice.
An older kernel ignores the field: read back, that is said too.
"""

from __future__ import annotations

import ctypes
import gc
import os
import platform
from collections.abc import Callable
from contextlib import contextmanager

#: sched_setattr and sched_getattr (the C library wraps neither), by machine
_SCHED_ATTR_CALLS = {"x86_64": (314, 315), "aarch64": (274, 275), "arm64": (274, 275)}


class _SchedAttr(ctypes.Structure):
    """Linux's ``struct sched_attr`` (include/uapi/linux/sched/types.h), first version."""

    _fields_ = [
        ("size", ctypes.c_uint32), ("sched_policy", ctypes.c_uint32),
        ("sched_flags", ctypes.c_uint64), ("sched_nice", ctypes.c_int32),
        ("sched_priority", ctypes.c_uint32), ("sched_runtime", ctypes.c_uint64),
        ("sched_deadline", ctypes.c_uint64), ("sched_period", ctypes.c_uint64),
        ("sched_util_min", ctypes.c_uint32), ("sched_util_max", ctypes.c_uint32),
    ]  # fmt: skip


def _sched_attr_calls() -> tuple[ctypes.CDLL, int, int]:
    calls = _SCHED_ATTR_CALLS.get(platform.machine())
    if not hasattr(os, "sched_getscheduler") or calls is None:
        raise OSError(f"no sched_setattr on {platform.system()} {platform.machine()}")
    return ctypes.CDLL(None, use_errno=True), *calls


def _syscall(libc: ctypes.CDLL, *args) -> None:
    if libc.syscall(*args) != 0:
        errno = ctypes.get_errno()
        raise OSError(errno, os.strerror(errno))


def scheduler_attributes() -> _SchedAttr:
    """This thread's scheduling attributes (``sched_getattr``); OSError where there are none."""
    libc, _, get = _sched_attr_calls()
    attr = _SchedAttr()
    _syscall(libc, get, 0, ctypes.byref(attr), ctypes.sizeof(attr), 0)
    return attr


def set_scheduler_attributes(attr: _SchedAttr) -> None:
    """``sched_setattr`` for this thread; OSError (with the kernel's reason) if refused."""
    libc, put, _ = _sched_attr_calls()
    attr.size = ctypes.sizeof(attr)
    _syscall(libc, put, 0, ctypes.byref(attr), 0)


def request_scheduler_slice(slice_us: int) -> Callable[[], None]:
    """Ask for an EEVDF slice of ``slice_us`` microseconds at normal priority; returns the
    call that gives the kernel's default slice back. OSError where the kernel refuses or
    ignores it."""
    before = scheduler_attributes()
    if before.sched_policy not in (os.SCHED_OTHER, getattr(os, "SCHED_BATCH", 3)):
        raise OSError(f"the slice is for normal priority, not policy {before.sched_policy}")
    wanted = _SchedAttr.from_buffer_copy(before)
    wanted.sched_runtime = int(slice_us) * 1000
    wanted.sched_flags = 0
    set_scheduler_attributes(wanted)
    if scheduler_attributes().sched_runtime != wanted.sched_runtime:
        raise OSError(f"this kernel ({platform.release()}) has no custom slice (Linux 6.12+)")

    def restore() -> None:  # 0: the kernel's default slice again (not a custom one of
        put_back = _SchedAttr.from_buffer_copy(before)  # the same length)
        put_back.sched_flags, put_back.sched_runtime = 0, 0
        set_scheduler_attributes(put_back)

    return restore


def collect_before_arming(cfg) -> None:
    """One full collection while nothing is armed, if the mission is to fly with the
    collector frozen (a process that compiled much can hold seconds of collecting: done
    once vehicles stream in OFFBOARD it would starve them of setpoints past COM_OF_LOSS_T)."""
    if cfg.gc_frozen:
        gc.collect()


@contextmanager
def mission_timing(cfg, say: Callable[[str], None]):
    """While the block runs: ``cfg.gc_frozen``, ``cfg.scheduler_slice_us``,
    ``cfg.realtime_priority``, ``cfg.cpu_affinity`` (a VehiclesConfig), each reported through
    ``say(text)``."""
    undo = []
    if cfg.cpu_affinity:
        try:
            before = os.sched_getaffinity(0)
            os.sched_setaffinity(0, set(cfg.cpu_affinity))
            undo.append(lambda: os.sched_setaffinity(0, before))
            say(f"running on cores {sorted(cfg.cpu_affinity)}")
        except (OSError, AttributeError) as exc:
            say(f"cpu_affinity {cfg.cpu_affinity} refused: {exc}")
    realtime = False
    if cfg.realtime_priority is not None:
        try:
            policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(cfg.realtime_priority))
            undo.append(lambda: os.sched_setscheduler(0, policy, param))
            realtime = True
            say(f"real-time priority {cfg.realtime_priority} (SCHED_FIFO)")
        except (OSError, AttributeError) as exc:
            say(f"real-time priority refused ({exc}): needs root, CAP_SYS_NICE or an rtprio "
                "limit; flying at normal priority")  # fmt: skip
    if cfg.scheduler_slice_us is not None and not realtime:  # SCHED_FIFO has no slice
        try:
            undo.append(request_scheduler_slice(cfg.scheduler_slice_us))
            say(f"scheduler slice {cfg.scheduler_slice_us} us")
        except OSError as exc:
            say(f"scheduler slice {cfg.scheduler_slice_us} us refused ({exc}); flying with "
                "the default slice")  # fmt: skip
    if cfg.gc_frozen:  # no collection here: it can take seconds in a large process (see
        gc.freeze()  # collect_before_arming), and the vehicles are in OFFBOARD by now
        gc.disable()
        undo.append(lambda: (gc.enable(), gc.unfreeze()))
    try:
        yield
    finally:
        for step in reversed(undo):
            step()
