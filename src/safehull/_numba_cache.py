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
