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
