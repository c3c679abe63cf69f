"""Result of a run: arrays, metrics, and their files (HDF5 + JSON), written atomically."""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from safehull._textio import strict_json
from safehull.atomic import atomic_path, staged_directory, write_bytes_atomic, write_text_atomic
from safehull.results.hdf5 import DATASET_AXES, LABELS, hdf5_image, write_header

RESULT_FILE = "result.h5"
METRICS_FILE = "metrics.json"


class ResultFileError(ValueError):
    """A result file that is missing, not HDF5, or not what its header says."""


#: A stored run is refused if its datasets would take more memory than this.
MAX_RESULT_BYTES = 16 * 2**30


@dataclass
class Result:
    """A finished run.

    Attributes
    ----------
    scenario_name : str
    scenario_text : str, the TOML it ran
    arrays : mapping of name -> ndarray (see ``UNITS`` / ``DESCRIPTIONS``); read lazily
        when loaded from a file
    metrics : dict, as in metrics.json
    """

    scenario_name: str
    scenario_text: str
    arrays: Mapping[str, np.ndarray]
    metrics: dict
    params: dict = field(default_factory=dict)
    #: A streamed run's result.h5, already written (the arrays are read from it): saving
    #: links or copies it and rewrites its header. Removed with the Result.
    streamed_file: Path | None = None

    def __getitem__(self, name: str) -> np.ndarray:
        return self.arrays[name]

    def save(
        self,
        directory: str | Path,
        replace: bool = False,
        writers: Sequence[Callable[[Result, Path], object]] = (),
    ) -> Path:
        """Write result.h5 and metrics.json (and what ``writers`` add) into ``directory``.

        All files are written into a hidden folder beside ``directory`` that then takes its
        name: on any failure nothing is left under ``directory``. Figures are one such
        writer (:func:`safehull.save_run` adds them; results know nothing of figures).

        Parameters
        ----------
        directory : the run's folder; it must not exist or be empty, unless ``replace``
        replace : replace an existing ``directory`` whole
        writers : callables ``(result, folder)`` writing more files into the folder

        Returns
        -------
        Path of the directory.
        """
        directory = Path(directory)
        with staged_directory(directory, replace=replace) as stage:
            self.write_files(stage)
            for write in writers:
                write(self, stage)
        return directory

    def write_files(self, directory: str | Path) -> None:
        """Write result.h5 and metrics.json into an existing folder (each atomically)."""
        directory = Path(directory)
        if self.streamed_file is not None:
            with atomic_path(directory / RESULT_FILE) as tmp:
                os.unlink(tmp)
                try:  # the stream was written beside the run folder: a link, no copy
                    os.link(self.streamed_file, tmp)
                except OSError:
                    shutil.copyfile(self.streamed_file, tmp)
                with h5py.File(tmp, "r+") as f:
                    write_header(f, self)
        else:
            write_bytes_atomic(directory / RESULT_FILE, hdf5_image(self))
        write_text_atomic(directory / METRICS_FILE, strict_json(self.metrics, indent=2) + "\n")


class LazyArrays(Mapping):
    """The datasets of a result.h5, read on first access (shapes were checked at load)."""

    def __init__(self, path: Path, shapes: dict[str, tuple]):
        self._path = path
        self._shapes = shapes
        self._cache: dict[str, np.ndarray] = {}

    def __getitem__(self, name: str) -> np.ndarray:
        if name not in self._shapes:
            raise KeyError(name)
        if name not in self._cache:
            try:
                with h5py.File(self._path, "r") as f:
                    data = f[name][()]
                    if f[name].attrs.get("MATLAB_class") == "logical":
                        data = data.astype(bool)
                    self._cache[name] = data
            except (OSError, ValueError, RuntimeError, KeyError) as exc:
                why = f"{self._path}: dataset '{name}' unreadable ({exc})"
                raise ResultFileError(why) from None
        return self._cache[name]

    def __iter__(self):
        return iter(self._shapes)

    def __len__(self) -> int:
        return len(self._shapes)


def load_result(directory: str | Path) -> Result:
    """Read a result directory written by :meth:`Result.save`.

    The header (scenario, metrics, parameters) is read at once; every dataset's shape and
    size are checked against it before anything is allocated, and the arrays are read on
    first access.

    Raises
    ------
    ResultFileError
        No result.h5, not an HDF5 file, a missing or malformed header, or a dataset whose
        shape or size does not match the header.
    """
    directory = Path(directory)
    path = directory / RESULT_FILE
    if not path.is_file():
        raise ResultFileError(f"{directory}: no {RESULT_FILE} (not a safehull run directory)")
    try:
        with h5py.File(path, "r") as f:
            try:
                name = str(f.attrs["scenario_name"])
                text = str(f.attrs["scenario_toml"])
                metrics = json.loads(f.attrs["metrics_json"])
                params = json.loads(f.attrs.get("params_json", "{}"))
            except (KeyError, TypeError, ValueError) as exc:
                raise ResultFileError(f"{path}: malformed header ({exc})") from None
            if not isinstance(metrics, dict) or not isinstance(params, dict):
                raise ResultFileError(f"{path}: malformed header (metrics, params)")
            shapes = {}
            for key in f:
                # A result file holds no link: an external or soft one would read another
                # file (or nothing) when the arrays are read.
                if not isinstance(f.get(key, getlink=True), h5py.HardLink):
                    raise ResultFileError(f"{path}: '{key}' is a link, not a dataset")
                if not isinstance(f[key], h5py.Dataset):
                    raise ResultFileError(f"{path}: '{key}' is not a dataset")
                shapes[key] = (tuple(f[key].shape), f[key].dtype.itemsize)
    except ResultFileError:
        raise
    except (OSError, ValueError, RuntimeError, KeyError) as exc:  # h5py: KeyError on a
        # damaged object header as on a missing name
        raise ResultFileError(f"{path}: not a readable HDF5 result ({exc})") from None
    _check_shapes(path, shapes, params)
    arrays = LazyArrays(path, {k: v[0] for k, v in shapes.items() if k not in LABELS})
    return Result(name, text, arrays, metrics, params)


def _check_shapes(path: Path, shapes: dict, params: dict) -> None:
    if "t" not in shapes or len(shapes["t"][0]) != 1:
        raise ResultFileError(f"{path}: no time axis 't'")
    sizes = {"T": shapes["t"][0][0]}
    for key, axis in (("n_followers", "N"), ("n_leaders", "M")):
        value = params.get(key)
        if not isinstance(value, int) or value < 0:
            raise ResultFileError(f"{path}: header lacks {key}")
        sizes[axis] = value
    if "margin" in shapes or "pairs" in shapes:
        raise ResultFileError(
            f"{path}: written by safehull 0.1 (a per-pair 'margin' log); re-run the scenario "
            "(its resolved text is in the file) to read it with this version"
        )
    total = 0
    for key, (shape, itemsize) in shapes.items():
        axes = DATASET_AXES.get(key)
        if axes is None:
            raise ResultFileError(f"{path}: unexpected dataset '{key}'")
        expected = tuple(sizes.get(a, a) if isinstance(a, str) else a for a in axes)
        if shape != expected:
            raise ResultFileError(
                f"{path}: dataset '{key}' has shape {shape}, the header implies {expected}"
            )
        total += int(np.prod(shape, dtype=np.float64)) * itemsize
    if total > MAX_RESULT_BYTES:
        raise ResultFileError(f"{path}: datasets would take {total / 2**30:.3g} GiB")
