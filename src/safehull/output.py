"""A run's folder: its name, its lock, and the result's files and figures written as one
unit (a hidden folder renamed into place)."""

from __future__ import annotations

import contextlib
import os
import re
import signal
import time
from pathlib import Path

from safehull.results.result import Result


class RunFolderError(ValueError):
    """The run's folder cannot take this run (bad input: exit 2 on the command line)."""


def save_run(
    result: Result, directory: str | Path, figures: bool = True, replace: bool = False,
    report: bool | None = None,
) -> Path:  # fmt: skip
    """Write result.h5, metrics.json, (optionally) the figures and the interactive report
    into ``directory``.

    Everything goes into a hidden folder that takes the run's name at the end (see
    :meth:`Result.save`): a failure leaves nothing under ``directory``.

    Parameters
    ----------
    result : Result
    directory : the run's folder; it must not exist or be empty, unless ``replace``
    figures : also write the PNG and PDF figures
    replace : replace an existing ``directory`` whole
    report : also write report.html (:mod:`safehull.views.report`); default: with the figures

    Returns
    -------
    Path of the directory.
    """
    writers = []
    if figures:
        from safehull.views.figures import (
            save_figures,  # matplotlib is loaded only when figures are drawn
        )

        writers.append(_best_effort(save_figures, "figures"))
    if figures if report is None else report:
        writers.append(_best_effort(_write_report, REPORT_FILE))
    return result.save(directory, replace=replace, writers=writers)


def _best_effort(write, what: str):
    """A view's writer that cannot lose the run: the data are written first; a view that
    cannot be drawn (a diverged run's overflowing samples, a degenerate axis) is skipped
    with one line on stderr saying which and why, and the libraries' warnings about such
    data stay inside it (they mean the same)."""
    import sys
    import warnings

    import numpy as np

    def best_effort(result, folder):
        try:
            with warnings.catch_warnings(), np.errstate(all="ignore"):
                warnings.simplefilter("ignore")
                write(result, folder)
        except Exception as exc:  # noqa: BLE001 - any failure of a view skips only it
            sys.stderr.write(f"warning: {what} not drawn ({type(exc).__name__}: {exc}); "
                             "the run's data are written\n")  # fmt: skip

    return best_effort


def _write_report(result: Result, folder: Path) -> None:
    from safehull.views.report import write_report  # plotly is loaded only for a report

    write_report([result], Path(folder) / REPORT_FILE)


#: The interactive report's name in a run folder.
REPORT_FILE = "report.html"


def safe_run_name(name: str) -> str:
    """A folder name from a scenario name: letters, digits, '.', '_' and '-' only, never
    '..' or hidden, at most 80 characters."""
    cleaned = re.sub(r"[^A-Za-z0-9._-]+", "-", name).strip(".-")
    cleaned = re.sub(r"\.{2,}", ".", cleaned)[:80].strip(".-")
    return cleaned or "run"


class OutputLock:
    """An exclusive lock on a run folder (a hidden lock file beside it), held while the
    run simulates and writes: a second run on the same folder is refused at once."""

    def __init__(self, out: Path):
        self.path = out.parent / f".{out.name}.lock"
        self.fd = None

    def acquire(self) -> None:
        import fcntl

        self.fd = os.open(self.path, os.O_CREAT | os.O_RDWR, 0o666)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(self.fd)
            self.fd = None
            target = self.path.parent / self.path.name[1 : -len(".lock")]
            raise RunFolderError(f"{target}: another run is writing there") from None

    def release(self) -> None:
        if self.fd is not None:
            with contextlib.suppress(OSError):
                os.unlink(self.path)
            os.close(self.fd)
            self.fd = None


def prepare_output(out: Path, force: bool) -> OutputLock:
    """Check, before simulating, that ``out`` can take this run; lock it. Exit 2 if not."""
    if out.exists() and not out.is_dir():
        raise RunFolderError(f"{out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise RunFolderError(f"{out}: holds another run or other files; --force replaces it whole")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        probe = out.parent / f".{out.name}.probe-{os.getpid()}"
        os.mkdir(probe)
        os.rmdir(probe)
    except OSError as exc:
        raise RunFolderError(f"{out}: cannot write there ({exc.strerror})") from None
    lock = OutputLock(out)
    lock.acquire()
    return lock


def write_run(result, out: Path, figures: bool, force: bool, report: bool | None = None) -> float:
    """Write the run; on Ctrl-C during the write, write it again without figures, marked
    interrupted, with Ctrl-C ignored (the samples are kept). Returns seconds taken."""
    t0 = time.perf_counter()
    try:
        save_run(result, out, figures=figures, replace=force or out.exists(), report=report)
    except KeyboardInterrupt:
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
        try:
            result.metrics["status"] = "interrupted"
            result.metrics.setdefault("status_reason", "interrupted while writing; no figures")
            save_run(result, out, figures=False, replace=True)
        finally:
            signal.signal(signal.SIGINT, previous)
        raise
    return time.perf_counter() - t0
