"""Where compiled code is cached.

numba's on-disk cache (``cache=True``) only notices edits to the file of the function it
compiles, not to the functions it calls in other modules. We therefore key the cache
directory on a hash of all of safehull's sources: an edited or upgraded safehull never
loads stale machine code, and an unchanged one compiles once per machine. The directory
is the user's cache folder, so read-only installs work too. ``NUMBA_CACHE_DIR`` set by
the user wins.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import sys
import time
from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent


def _source_hash() -> str:
    digest = hashlib.sha256()
    for path in sorted(_PACKAGE.rglob("*.py")):
        digest.update(path.relative_to(_PACKAGE).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def cache_dir() -> Path:
    """The numba cache directory in use."""
    return Path(os.environ["NUMBA_CACHE_DIR"])


def configure() -> None:
    """Point numba's cache at a per-source-version folder (before any @njit is defined)."""
    if "NUMBA_CACHE_DIR" not in os.environ:
        base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
        os.environ["NUMBA_CACHE_DIR"] = str(base / "safehull" / "numba" / _source_hash())
    if "numba" in sys.modules:  # imported before us: its config already read the env
        sys.modules["numba"].config.CACHE_DIR = os.environ["NUMBA_CACHE_DIR"]


def has_cached_function(module: str, function: str) -> bool:
    """Whether ``function`` of the module whose file is ``module``.py is compiled on disk."""
    root = cache_dir()
    return root.is_dir() and any(root.rglob(f"{module}.{function}-*.nbi"))


def has_cached_engine(function: str = "run_steps") -> bool:
    """Whether a function of the loop (sim/loop.py; run_steps by default) is compiled on disk."""
    return has_cached_function("loop", function)


@contextlib.contextmanager
def first_compilation(name: str, cached: bool):
    """Hold an exclusive lock named ``name`` in the cache folder around a first call that
    compiles (``cached`` False), so that processes starting at once compile it once.

    Several processes of a fresh install (a Dask sweep's workers, the test workers, a
    station and its vehicles) reaching the same function together would each compile it
    (numba's cache is shared only once written): minutes of CPU, each. Under the lock the
    first compiles and writes the cache, the others wait and then load it. Where the
    platform has no ``fcntl`` (Windows) the call just compiles.
    """
    if cached:
        yield
        return
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    root = cache_dir()
    root.mkdir(parents=True, exist_ok=True)
    with open(root / f"{name}.lock", "a+") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def compiling_elsewhere(name: str) -> bool:
    """Whether a process holds the lock of :func:`first_compilation` ``name`` now (False
    where the platform has no ``fcntl``)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        return False
    path = cache_dir() / f"{name}.lock"
    if not path.exists():
        return False
    with open(path, "a+") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        fcntl.flock(handle, fcntl.LOCK_UN)
        return False


#: How often a process waiting for another's compilation looks at the cache (s).
SHARED_POLL_S = 0.25
#: The follower's law, compiled and cached once as its own block and inlined by LLVM into
#: every compiled caller (docs/design.md, decision 38): the simulator's loops, the
#: station's tick, ``compiled_follower_law``.
FOLLOWER_LAW = ("follower", "follower_law")
#: The first compilations (:func:`first_compilation` names) that compile the law on the way.
LOOP_COMPILATIONS = ("run_steps", "run_steps_crewed")


def await_shared(blocks, compilations, poll_s: float = SHARED_POLL_S, sleep=time.sleep) -> int:
    """Wait while one of the first compilations named ``compilations`` runs in another
    process and some (module, function) of ``blocks`` is not on disk yet.

    That compilation writes each block to the cache as soon as the block is compiled
    (numba caches every function it compiles on the way, about half-way through the loop's
    compilation for the follower's law); this process then loads it instead of compiling
    the same block beside it, minutes of CPU on a small machine. Returns the looks it took
    (0: nothing to wait for)."""
    looks = 0
    while not all(has_cached_function(*block) for block in blocks) and any(
        compiling_elsewhere(name) for name in compilations
    ):
        looks += 1
        sleep(poll_s)
    return looks
