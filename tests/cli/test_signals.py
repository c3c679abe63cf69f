"""Interrupts swallowed by a finalizer are raised again (cli.signals).

A handler's exception raised inside a ``__del__`` is only printed by Python and the code
goes on; a SIGTERM sent during numba's first compilation was lost that way and the run
exited 0 at its end. Here the finalizer swallows the interrupt exactly as there (the
handler runs inside ``signal.raise_signal``, within the ``__del__``)."""

from __future__ import annotations

import signal
import threading
import time

import pytest

from safehull.cli.signals import (
    InterruptOnce,
    Terminated,
    TerminateHandler,
    catch_swallowed_interrupts,
)

#: How long the main thread waits for the interrupt raised again: far beyond the
#: redelivery's few milliseconds on a loaded machine.
PATIENCE_S = 30.0


class _RaisesInItsFinalizer:
    def __init__(self, signum):
        self.signum = signum
        self.swallowed = threading.Event()

    def __del__(self):
        try:
            signal.raise_signal(self.signum)  # the handler runs here and raises
        finally:
            self.swallowed.set()


def _swallow(signum) -> None:
    obj = _RaisesInItsFinalizer(signum)
    swallowed = obj.swallowed
    del obj  # the exception stays inside __del__: this statement completes
    assert swallowed.is_set()


def _idle_until_interrupted() -> None:
    """Run Python code in the main thread (where the interrupt is raised) for a while."""
    tick = threading.Event()
    deadline = time.monotonic() + PATIENCE_S
    while time.monotonic() < deadline:
        tick.wait(0.001)


@pytest.fixture
def handler_for():
    previous = {}

    def install(signum, handler):
        previous.setdefault(signum, signal.signal(signum, handler))
        return handler

    yield install
    for signum, handler in previous.items():
        signal.signal(signum, handler)


def test_a_sigterm_swallowed_by_a_finalizer_is_raised_again(handler_for, capsys):
    received: list[int] = []
    handler_for(signal.SIGTERM, TerminateHandler(received))
    with catch_swallowed_interrupts(), pytest.raises(Terminated) as caught:
        _swallow(signal.SIGTERM)
        _idle_until_interrupted()
    assert caught.value.signum == signal.SIGTERM
    assert received == [signal.SIGTERM]  # one signal taken, raised twice
    assert "Exception ignored" not in capsys.readouterr().err


def test_a_first_ctrl_c_swallowed_is_still_the_first(handler_for, capsys):
    handler = handler_for(signal.SIGINT, InterruptOnce())
    with catch_swallowed_interrupts(), pytest.raises(KeyboardInterrupt) as caught:
        _swallow(signal.SIGINT)
        _idle_until_interrupted()
    assert caught.value.raised_by is handler
    assert handler.count == 1 and not handler.again
    # the next Ctrl-C is the second one: acknowledged while the samples are written
    handler(signal.SIGINT, None)
    assert "2 more time(s)" in capsys.readouterr().err


def test_a_plain_ctrl_c_swallowed_is_raised_again(handler_for):
    """Where Python's own handler held SIGINT, a RaisingHandler holds it meanwhile."""
    handler_for(signal.SIGINT, signal.default_int_handler)
    with catch_swallowed_interrupts(), pytest.raises(KeyboardInterrupt):
        _swallow(signal.SIGINT)
        _idle_until_interrupted()
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # given back


def test_other_unraisable_exceptions_go_to_the_previous_hook(monkeypatch):
    import sys

    seen = []
    monkeypatch.setattr(sys, "unraisablehook", lambda u: seen.append(type(u.exc_value)))

    class _Fails:
        def __del__(self):
            raise ValueError("not an interrupt")

    with catch_swallowed_interrupts():
        _Fails()
    assert seen == [ValueError]
    assert sys.unraisablehook is not None and sys.unraisablehook.__name__ == "<lambda>"


def test_a_delivery_that_falls_inside_the_hook_is_made_again(handler_for, monkeypatch):
    """On a loaded machine the redelivery can come before the hook has returned (it did, on
    a clean-clone run: the timer fired while the hook started it); raised there, it would be
    lost too. The handler puts it off and the hook delivers once more."""
    from safehull.cli import signals

    received: list[int] = []
    handler_for(signal.SIGTERM, TerminateHandler(received))
    made = signals._redeliver
    calls = []

    def redeliver(timers, signum):
        calls.append(signum)
        if len(calls) == 1:  # as a timer firing at once, inside the hook
            signal.raise_signal(signum)
        else:
            made(timers, signum)

    monkeypatch.setattr(signals, "_redeliver", redeliver)
    with catch_swallowed_interrupts(), pytest.raises(Terminated):
        _swallow(signal.SIGTERM)
        _idle_until_interrupted()
    # once more at least (a loaded machine can put a later delivery off as well)
    assert len(calls) >= 2 and set(calls) == {signal.SIGTERM} and received == [signal.SIGTERM]
