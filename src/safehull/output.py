"""A run's folder: the result's data files and its figures, written as one unit."""

from __future__ import annotations

from pathlib import Path

from .results import Result


def save_run(
    result: Result, directory: str | Path, figures: bool = True, replace: bool = False
) -> Path:
    """Write result.h5, metrics.json and (optionally) the figures into ``directory``.

    Everything goes into a hidden folder that takes the run's name at the end (see
    :meth:`Result.save`): a failure leaves nothing under ``directory``.

    Parameters
    ----------
    result : Result
    directory : the run's folder; it must not exist or be empty, unless ``replace``
    figures : also write the PNG and PDF figures
    replace : replace an existing ``directory`` whole

    Returns
    -------
    Path of the directory.
    """
    if not figures:
        return result.save(directory, replace=replace)
    from .figures import save_figures  # matplotlib is loaded only when figures are drawn

    return result.save(directory, replace=replace, writers=(save_figures,))
