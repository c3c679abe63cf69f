"""The first compilation is made under a lock in the cache folder (_numba_cache.py): while
one process compiles, another reaching the same function waits for it, then loads it."""

from __future__ import annotations

import fcntl

import pytest

from safehull import _numba_cache


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    return tmp_path


def _free(path) -> bool:
    """Whether another open file description can take the lock now (without waiting)."""
    with open(path, "a+") as other:
        try:
            fcntl.flock(other, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return False
        fcntl.flock(other, fcntl.LOCK_UN)
        return True


def test_a_compilation_holds_the_lock_and_releases_it_even_on_error(cache):
    lock = cache / "run_steps.lock"
    with _numba_cache.first_compilation("run_steps", cached=False):
        assert lock.exists() and not _free(lock)
    assert _free(lock)
    with pytest.raises(RuntimeError), _numba_cache.first_compilation("run_steps", cached=False):
        assert not _free(lock)
        raise RuntimeError("a compilation that failed")
    assert _free(lock)


def test_a_cached_function_takes_no_lock(cache):
    with _numba_cache.first_compilation("follower_law", cached=True):
        assert not (cache / "follower_law.lock").exists()


def test_a_compilation_under_way_is_seen_from_another_open_file(cache):
    assert not _numba_cache.compiling_elsewhere("run_steps")  # no lock file yet
    with _numba_cache.first_compilation("run_steps", cached=False):
        assert _numba_cache.compiling_elsewhere("run_steps")
        assert not _numba_cache.compiling_elsewhere("run_steps_crewed")
    assert not _numba_cache.compiling_elsewhere("run_steps")


def _cached_after(cache, looks: int):
    """A sleep that writes the law's cache entry at its ``looks``-th call."""
    calls = []

    def sleep(seconds):
        calls.append(seconds)
        if len(calls) == looks:
            (cache / "control_x").mkdir()
            (cache / "control_x" / "follower.follower_law-1.py311.nbi").write_bytes(b"")

    return sleep, calls


def test_the_law_is_awaited_while_a_loop_compiles_it_elsewhere(cache):
    """A station starting while a simulator's loop compiles waits for the law that loop
    writes on the way (then loads it), instead of compiling it a second time beside it."""
    sleep, calls = _cached_after(cache, looks=3)
    with _numba_cache.first_compilation("run_steps_crewed", cached=False):
        looks = _numba_cache.await_shared((_numba_cache.FOLLOWER_LAW,),
                                          _numba_cache.LOOP_COMPILATIONS, sleep=sleep)  # fmt: skip
    assert looks == 3 and calls == [_numba_cache.SHARED_POLL_S] * 3
    assert _numba_cache.has_cached_function(*_numba_cache.FOLLOWER_LAW)


def test_nothing_is_awaited_without_a_compilation_under_way(cache):
    sleep, calls = _cached_after(cache, looks=1)
    (cache / "run_steps.lock").touch()  # a lock file left by a finished compilation
    looks = _numba_cache.await_shared((_numba_cache.FOLLOWER_LAW,),
                                      _numba_cache.LOOP_COMPILATIONS, sleep=sleep)  # fmt: skip
    assert looks == 0 and calls == []


def test_the_wait_ends_when_the_compilation_ends_without_the_law(cache):
    """A loop's compilation that failed (or never reaches the law) releases its lock: the
    waiting process then compiles the law itself."""
    import threading

    released = threading.Event()
    holding = threading.Event()

    def compile_then_fail():
        with _numba_cache.first_compilation("run_steps", cached=False):
            holding.set()
            released.wait()

    thread = threading.Thread(target=compile_then_fail)
    thread.start()
    holding.wait()
    calls = []

    def sleep(seconds):
        calls.append(seconds)
        if len(calls) == 2:
            released.set()
            thread.join()

    looks = _numba_cache.await_shared((_numba_cache.FOLLOWER_LAW,),
                                      _numba_cache.LOOP_COMPILATIONS, sleep=sleep)  # fmt: skip
    assert looks == 2 and not _numba_cache.has_cached_function(*_numba_cache.FOLLOWER_LAW)
