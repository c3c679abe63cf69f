"""Ctrl-C and SIGTERM for a command: the exceptions they raise, and none of them lost.

Python runs a signal's handler in the main thread between two bytecodes, wherever that
thread is. Inside a finalizer (a ``__del__``, a weakref callback; numba's compiler runs
thousands of them, llvmlite's object references each taking a lock that tells numba's
event listeners) an exception raised by the handler is only printed, "Exception ignored
in ...", and the code that was running goes on: a SIGTERM sent during a first compilation
was lost, the run went on to its end and exited 0. Here such a swallowed interrupt is
seen by ``sys.unraisablehook`` and raised again, as the same signal, a moment later from
another thread (``_thread.interrupt_main``), when the main thread is back out of the
finalizer; a handler told so raises it without counting it as a second Ctrl-C. A
delivery that comes while the hook itself runs (a loaded machine) is put off by the
handler and made once more by the hook.
"""

from __future__ import annotations

import _thread
import contextlib
import functools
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
        self.deferred = False  # a call fell inside the hook: it must deliver once more

    def __call__(self, signum, frame) -> None:
        if not self.again and not self.received(signum):
            return
        if _within(frame, _on_unraisable):  # raised here, it would be lost as well
            self.again = self.deferred = True
            return
        self.again = False
        exc = self.exception()
        exc.raised_by, exc.signum = self, signum
        raise exc

    def received(self, signum) -> bool:
        """Note a signal; whether it interrupts (raises)."""
        return True

    def exception(self) -> KeyboardInterrupt:
        return KeyboardInterrupt()


def _within(frame, function) -> bool:
    """Whether ``frame`` or one that called it runs ``function``."""
    code = function.__code__
    while frame is not None:
        if frame.f_code is code:
            return True
        frame = frame.f_back
    return False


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


def _on_unraisable(previous, timers: list, unraisable) -> None:
    """``sys.unraisablehook`` while :func:`catch_swallowed_interrupts` is held."""
    exc = unraisable.exc_value
    try:
        handler, signum = exc.raised_by, exc.signum
    except AttributeError:  # not raised by a RaisingHandler
        previous(unraisable)
        return
    handler.again = True
    _redeliver(timers, signum)
    # A delivery that came while this hook ran was put off (RaisingHandler): once more.
    # The test is the hook's last step: no call follows it, so no handler runs after it.
    while handler.deferred:
        handler.deferred = False
        _redeliver(timers, signum)


def _redeliver(timers: list, signum: int) -> None:
    timer = threading.Timer(REDELIVER_AFTER_S, _thread.interrupt_main, (signum,))
    timer.daemon = True
    timers.append(timer)
    timer.start()


@contextlib.contextmanager
def catch_swallowed_interrupts():
    """While held, an interrupt raised by a :class:`RaisingHandler` and swallowed by a
    finalizer is raised again in the main thread. Python's own Ctrl-C handler (which
    cannot tell that it runs inside this hook) is replaced by a RaisingHandler meanwhile."""
    previous = sys.unraisablehook
    timers: list[threading.Timer] = []
    plain = None
    with contextlib.suppress(ValueError, TypeError):  # the main thread only
        if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
            plain = signal.signal(signal.SIGINT, RaisingHandler())
    sys.unraisablehook = functools.partial(_on_unraisable, previous, timers)
    try:
        yield
    finally:
        sys.unraisablehook = previous
        for timer in timers:
            timer.cancel()
        if plain is not None:
            signal.signal(signal.SIGINT, plain)
