"""``safehull warmup`` (cli/warmup.py): each part compiled into the cache the commands read,
a compiled part loaded and not compiled again, a part without its extra skipped with a word,
a wrong part refused."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from safehull.cli import warmup
from safehull.cli.main import main


def test_a_part_is_compiled_into_a_fresh_cache_then_found_there(tmp_path):
    """In a fresh cache folder (its own process, as a user's first install): the vehicle's
    model is compiled where the commands look for it (numba's index of fly_steps appears),
    and a second warmup finds it and compiles nothing."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    command = [sys.executable, "-m", "safehull", "warmup", "vehicle", "--workers", "1"]
    first = subprocess.run(command, env=env, capture_output=True, text=True, timeout=900)
    assert first.returncode == 0, first.stderr
    assert "compiling the simulated vehicle's model in 1 process" in first.stdout
    assert "the simulated vehicle's model: " in first.stdout and "ready in" in first.stdout
    assert list((tmp_path / "cache").rglob("vehicle_model.fly_steps-*.nbi"))
    second = subprocess.run(command, env=env, capture_output=True, text=True, timeout=300)
    assert second.returncode == 0, second.stderr
    assert "the simulated vehicle's model: compiled already" in second.stdout
    assert "compiling" not in second.stdout


def test_compiled_parts_start_no_process_and_missing_extras_are_said(monkeypatch):
    said = []

    def no_pool(*args, **kwargs):
        raise AssertionError("a process pool was started for nothing to compile")

    import concurrent.futures

    monkeypatch.setattr(concurrent.futures, "ProcessPoolExecutor", no_pool)
    monkeypatch.setattr("safehull._numba_cache.has_cached_function", lambda m, f: True)
    monkeypatch.setattr(warmup, "_missing_extra",
                        lambda part: "needs pymavlink" if part == "law" else None)  # fmt: skip
    outcome = warmup.warm_up(say=said.append)
    assert outcome == {"simulator": "cached", "law": "needs pymavlink", "vehicle": "cached"}
    assert said == [
        "  the simulator: compiled already",
        "  the follower law: skipped (needs pymavlink)",
        "  the simulated vehicle's model: compiled already",
    ]


def test_the_threaded_loop_is_compiled_when_named_and_looked_for_where_runs_find_it(
    monkeypatch, cache_lookups
):
    looked = cache_lookups
    monkeypatch.setattr(warmup, "_missing_extra", lambda part: None)
    assert "threads" not in warmup.warm_up(say=lambda text: None)  # not in a bare warmup
    assert ("crew", "run_steps_crewed") not in looked
    said = []
    assert warmup.warm_up(("threads",), say=said.append) == {"threads": "cached"}
    # the function sim.drive.run_engine looks for before a run on several threads
    assert looked[-1] == ("crew", "run_steps_crewed")
    assert said == ["  the simulator on several threads: compiled already"]


def test_a_wrong_part_or_worker_count_is_refused(capsys):
    assert main(["warmup", "simulater"]) == 2
    assert (
        "no part simulater: the parts are simulator, law, vehicle, threads"
        in capsys.readouterr().err
    )
    assert main(["warmup", "vehicle", "--workers", "0"]) == 2
    assert "--workers must be at least 1" in capsys.readouterr().err
    with pytest.raises(ValueError, match="no compiled part"):
        warmup.compile_part("nonsense")


class _InlinePool:
    """A process pool that runs each job at once in this process (so a monkeypatched part
    is the one that runs)."""

    def __init__(self, *args, **kwargs):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def submit(self, fn, *args):
        from concurrent.futures import Future

        future = Future()
        try:
            future.set_result(fn(*args))
        except Exception as exc:  # noqa: BLE001 - handed to the caller, as a pool does
            future.set_exception(exc)
        return future


def _compile_inline(monkeypatch, compile_part, pool=_InlinePool, cached=lambda m, f: False):
    """warm_up with ``compile_part`` run by ``pool``, nothing on disk (or ``cached``), every
    extra installed."""
    import concurrent.futures

    monkeypatch.setattr(concurrent.futures, "ProcessPoolExecutor", pool)
    monkeypatch.setattr("safehull._numba_cache.has_cached_function", cached)
    monkeypatch.setattr(warmup, "_missing_extra", lambda part: None)
    monkeypatch.setattr(warmup, "compile_part", compile_part)


def test_a_failed_compilation_names_its_part_and_exits_1(monkeypatch, capsys):
    def fails(part):
        if part == "law":
            raise MemoryError("out of memory in LLVM")
        return 1.0

    _compile_inline(monkeypatch, fails)
    assert main(["warmup"]) == 1
    captured = capsys.readouterr()
    assert "the simulator: 1 s" in captured.out
    assert ("safehull warmup: compiling the follower law failed: MemoryError: out of memory "
            "in LLVM") in captured.err  # fmt: skip
    assert "Traceback" not in captured.err


class _RecordingPool(_InlinePool):
    """A pool that runs every part but the simulator at once; the simulator's future stays
    pending (its process compiling) until the test completes it."""

    submitted: list[str] = []
    simulator = None

    def submit(self, fn, *args):
        from concurrent.futures import Future

        type(self).submitted.append(args[0])
        if args[0] == "simulator":
            type(self).simulator = Future()
            return type(self).simulator
        if args[0] == "law":  # the simulator's process goes on and ends
            type(self).simulator.set_result(5.0)
        return super().submit(fn, *args)


def test_the_law_starts_once_the_simulator_has_written_the_shared_law(monkeypatch, capsys):
    """Beside the simulator, the law's part is started only after the simulator's process
    has put the shared law on disk (decision 38): the vehicle's part first, the law's not
    while the law is missing; once it is there, the law is started and loads it."""

    looks = []

    def has_cached(module, function):
        if (module, function) != ("follower", "follower_law"):
            return False
        looks.append(list(_RecordingPool.submitted))
        if len(looks) == 3:  # the simulator's process writes the law while compiling on
            return True
        return False

    _RecordingPool.submitted = []
    _compile_inline(monkeypatch, lambda part: 2.0, _RecordingPool, has_cached)
    monkeypatch.setattr(warmup, "SHARED_POLL_S", 0.001)
    outcome = warmup.warm_up(workers=2, say=lambda text: None)
    assert looks[:3] == [["simulator", "vehicle"]] * 3  # waited: the law not yet started
    assert _RecordingPool.submitted == ["simulator", "vehicle", "law"]
    assert outcome == {"simulator": 5.0, "law": 2.0, "vehicle": 2.0}


def test_a_simulator_that_fails_lets_the_law_compile_its_own(monkeypatch):
    """If the simulator's process ends without the shared law (it failed), the law's part
    starts at once and compiles the law itself; the failure is still reported."""
    compiled = []

    def compile_part(part):
        compiled.append(part)
        if part == "simulator":
            raise MemoryError("out of memory in LLVM")
        return 1.0

    _compile_inline(monkeypatch, compile_part)
    with pytest.raises(RuntimeError, match="compiling the simulator failed"):
        warmup.warm_up(workers=2, say=lambda text: None)
    assert compiled == ["simulator", "vehicle", "law"]
