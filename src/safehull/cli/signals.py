"""Ctrl-C and SIGTERM for a command: the exceptions they raise, and none of them lost.

Python runs a signal's handler in the main thread between two bytecodes, wherever that
thread is. Inside a finalizer (a ``__del__``, a weakref callback; numba's compiler runs
thousands of them, llvmlite's object references each taking a lock that tells numba's
event listeners) an exception raised by the handler is only printed, "Exception ignored
in ...", and the code that was running goes on: a SIGTERM sent during a first compilation
was lost, the run went on to its end and exited 0. Here such a swallowed interrupt is
seen by ``sys.unraisablehook`` and raised again, as the same signal, a moment later from
another thread (``_thread.interrupt_main``), when the main thread is back out of the
finalizer; a handler told so raises it without counting it as a second Ctrl-C.
"""

from __future__ import annotations

import _thread
import contextlib
import signal
import sys
import threading

#: How long after a swallowed interrupt it is raised again: the finalizer that swallowed it
#: returns in microseconds; a delivery that lands in another finalizer is caught again.
REDELIVER_AFTER_S = 0.005


class Terminated(KeyboardInterrupt):
    """SIGTERM, handled like Ctrl-C (partial run kept, nothing half-written left)."""


class RaisingHandler:
    """A signal handler that raises an exception in the main thread, and raises it again
    once :func:`catch_swallowed_interrupts` has seen it swallowed."""

    def __init__(self):
        self.again = False  # the last exception was swallowed: the next call is its redelivery

    def __call__(self, signum, frame) -> None:
        if self.again:
            self.again = False
        elif not self.received(signum):
            return
        exc = self.exception()
        exc.raised_by, exc.signum = self, signum
        raise exc

    def received(self, signum) -> bool:
        """Note a signal; whether it interrupts (raises)."""
        return True

    def exception(self) -> KeyboardInterrupt:
        return KeyboardInterrupt()


class TerminateHandler(RaisingHandler):
    """SIGTERM raises :class:`Terminated`; ``received`` lists the signals taken."""

    def __init__(self, received: list[int]):
        super().__init__()
        self.signals = received

    def received(self, signum) -> bool:
        self.signals.append(signum)
        return True

    def exception(self) -> KeyboardInterrupt:
        return Terminated()


class InterruptOnce(RaisingHandler):
    """A SIGINT handler for a run: the first Ctrl-C interrupts it (KeyboardInterrupt, as by
    default: the samples so far are kept); the next two, while those samples are being
    written, are only acknowledged (an impatient second Ctrl-C used to land in a weakref
    callback or the write: "Exception ignored ... KeyboardInterrupt"); a fourth gives up."""

    def __init__(self):
        super().__init__()
        self.count = 0

    def received(self, signum) -> bool:
        self.count += 1
        if self.count == 1 or self.count > 3:
            return True
        sys.stderr.write("interrupted: writing the samples so far, a moment (Ctrl-C "
                         f"{4 - self.count} more time(s) to drop them)\n")  # fmt: skip
        sys.stderr.flush()
        return False


@contextlib.contextmanager
def interrupt_once():
    """Hold :class:`InterruptOnce` as the SIGINT handler (main thread only; elsewhere, or
    where SIGINT is ignored, as a launcher without job control leaves it, nothing)."""
    previous = None
    with contextlib.suppress(ValueError, TypeError):
        if signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:
            previous = signal.signal(signal.SIGINT, InterruptOnce())
    try:
        yield
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)


@contextlib.contextmanager
def catch_swallowed_interrupts():
    """While held, an interrupt raised by a :class:`RaisingHandler` (or by Python's own
    Ctrl-C handler) and swallowed by a finalizer is raised again in the main thread."""
    previous = sys.unraisablehook
    pending: list[threading.Timer] = []

    def hook(unraisable) -> None:
        exc = unraisable.exc_value
        handler = getattr(exc, "raised_by", None)
        if handler is not None:
            handler.again = True
            signum = exc.signum
        elif type(exc) is KeyboardInterrupt and (
            signal.getsignal(signal.SIGINT) is signal.default_int_handler
        ):
            signum = signal.SIGINT
        else:
            previous(unraisable)
            return
        timer = threading.Timer(REDELIVER_AFTER_S, _thread.interrupt_main, (signum,))
        timer.daemon = True
        pending.append(timer)
        timer.start()

    sys.unraisablehook = hook
    try:
        yield
    finally:
        sys.unraisablehook = previous
        for timer in pending:
            timer.cancel()
