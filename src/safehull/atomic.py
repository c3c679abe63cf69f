"""Files written atomically: a file appears whole or not at all, a run's folder appears with
all its files or not at all (staged beside it, then renamed)."""

from __future__ import annotations

import contextlib
import os
import shutil
import uuid
from collections.abc import Iterator
from pathlib import Path


def _unique_sibling(target: Path, tag: str) -> Path:
    return target.parent / f".{target.name}.{tag}-{os.getpid()}-{uuid.uuid4().hex[:8]}"


@contextlib.contextmanager
def atomic_path(target: Path) -> Iterator[Path]:
    """Yield a temporary path beside ``target``; move it over ``target`` on success.

    Readers never see a half-written file and a failure (or Ctrl-C) leaves any old file
    intact and no temporary behind. The file is created with the process's umask.
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = _unique_sibling(target, "tmp")
    os.close(os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666))
    try:
        yield tmp
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_bytes_atomic(target: Path, data: bytes) -> None:
    with atomic_path(target) as tmp, open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def write_text_atomic(target: Path, text: str) -> None:
    write_bytes_atomic(target, text.encode("utf-8"))


@contextlib.contextmanager
def staged_directory(target: Path, replace: bool = False) -> Iterator[Path]:
    """Yield an empty hidden folder beside ``target``; on success it becomes ``target``.

    Everything of a run is written there first, so a failure, Ctrl-C or SIGTERM leaves
    nothing under the final name (and any earlier run there intact). With ``replace`` an
    existing ``target`` is replaced whole, never merged.

    Raises
    ------
    FileExistsError
        ``target`` exists, is not empty, and ``replace`` is False.
    """
    target = Path(target)
    if target.exists() and not replace and (not target.is_dir() or any(target.iterdir())):
        raise FileExistsError(f"{target} exists and is not empty")
    target.parent.mkdir(parents=True, exist_ok=True)
    stage = _unique_sibling(target, "partial")
    os.mkdir(stage)  # umask applies (mkdtemp would make it 0700)
    try:
        yield stage
        if target.exists():
            old = _unique_sibling(target, "old")
            os.rename(target, old)
            os.rename(stage, target)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(stage, target)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
