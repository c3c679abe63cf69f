"""Result of a run: arrays, metrics, and their files (HDF5 + JSON), written atomically."""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import uuid
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from ._textio import strict_json
from .engine import run_engine
from .leaders import evaluate_leaders
from .metrics import compute_metrics
from .plant.disturbance import total_disturbance

RESULT_FILE = "result.h5"
METRICS_FILE = "metrics.json"

#: Units of every dataset in result.h5 (also stored as the ``units`` attribute).
UNITS = {
    "t": "s",
    "x": "m",
    "v": "m/s",
    "u": "m/s^2",
    "u_nominal": "m/s^2",
    "a": "m/s^2",
    "x_desired": "m",
    "v_desired": "m/s",
    "leader_p": "m",
    "leader_q": "m/s",
    "delta": "m/s^2",
    "delta_hat": "m/s^2",
    "vhat_desired": "m/s",
    "pair_margin": "m",
    "nearest_follower": "1 (1-based follower number; 0: none)",
    "qp_modified": "1",
    "qp_infeasible": "1",
    "attitude": "1 (rotation matrix, body to world)",
    "wall_margin": "m",
    "obstacle_margin": "m",
    "thrust": "N",
}

DESCRIPTIONS = {
    "t": "sample times (T,)",
    "x": "follower positions (T, N, 3), world ENU",
    "v": "follower velocities (T, N, 3)",
    "u": "applied input u_i* (T, N, 3) of (2), includes gravity compensation",
    "u_nominal": "nominal input u_bar_i (41) (T, N, 3)",
    "a": "commanded acceleration a_i = u_i + g_bar (T, N, 3)",
    "x_desired": "x_id of (22) (T, N, 3) (global truth, for evaluation only)",
    "v_desired": "v_id = d/dt x_id (T, N, 3)",
    "leader_p": "leader positions (T, M, 3)",
    "leader_q": "leader velocities (T, M, 3)",
    "delta": "true lumped disturbance Delta_i (T, N, 3)",
    "delta_hat": "ESO estimate Delta_hat_i (17) at t_k, after that period's update (T, N, 3)",
    "vhat_desired": "FTO estimate v_hat_id (24) at t_k, after that period's update (T, N, 3)",
    "pair_margin": "||Lambda^-1 x_ij|| - D_s of each follower i to its nearest follower j (T, N)",
    "nearest_follower": "that nearest follower j (T, N)",
    "qp_modified": "the filter changed u_bar_i at this sample (T, N); uint8 0/1, logical",
    "qp_infeasible": "the QP was infeasible at this sample (T, N); uint8 0/1, logical",
    "attitude": "rigid body: attitude R_i (T, N, 3, 3)",
    "wall_margin": "clearance of each follower's ellipsoid to its nearest wall (T, N)",
    "obstacle_margin": "clearance of each follower's ellipsoid to its nearest obstacle (T, N)",
    "thrust": "rigid body: collective thrust command f_i (T, N)",
}


class ResultFileError(ValueError):
    """A result file that is missing, not HDF5, or not what its header says."""


#: A stored run is refused if its datasets would take more memory than this.
MAX_RESULT_BYTES = 16 * 2**30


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


def _write_header(f: h5py.File, result: Result) -> None:
    from . import __version__

    f.attrs["scenario_name"] = result.scenario_name
    f.attrs["scenario_toml"] = result.scenario_text
    f.attrs["metrics_json"] = strict_json(result.metrics)
    f.attrs["params_json"] = strict_json(result.params)
    f.attrs["safehull_version"] = __version__


def _describe(ds, name: str) -> None:
    ds.attrs["units"] = UNITS.get(name, "")
    ds.attrs["description"] = DESCRIPTIONS.get(name, "")


#: Datasets that label the axes of the others (HDF5 dimension scales and names): in the
#: file for any reader (MATLAB, xarray), not among a Result's arrays.
LABELS = ("follower", "leader", "axis", "follower_name", "leader_name")


def _stored(arr: np.ndarray) -> tuple[np.ndarray, dict]:
    """An array as stored: booleans as uint8 marked MATLAB_class = "logical" (so MATLAB
    reads a logical; h5py's own boolean type is an enum MATLAB reads as strings)."""
    arr = np.asarray(arr)
    if arr.dtype == np.bool_:
        return arr.astype(np.uint8), {"MATLAB_class": "logical"}
    return arr, {}


def _annotate(f: h5py.File, params: dict) -> None:
    """Dimension scales on every dataset: t (time), follower (1..N), leader (N+1..N+M, the
    paper's node numbers) and axis (x, y, z), names of followers and leaders, and the
    sampling period as an attribute."""
    n, m = int(params["n_followers"]), int(params["n_leaders"])
    scales = {
        "follower": (np.arange(1, n + 1), "follower number (1..N, as in the paper)"),
        "leader": (np.arange(n + 1, n + m + 1), "leader node number (N+1..N+M, as in the paper)"),
        "axis": (np.array([b"x", b"y", b"z"]), "vector component: world ENU x, y, z"),
        "follower_name": (np.array([f"follower {i}".encode() for i in range(1, n + 1)]),
                          "follower names (N,)"),
        "leader_name": (np.array([f"leader {j}".encode() for j in range(n + 1, n + m + 1)]),
                        "leader names (M,)"),
    }  # fmt: skip
    for name, (values, text) in scales.items():
        if name not in f:
            ds = f.create_dataset(name, data=values)
            ds.attrs["units"] = "1"
            ds.attrs["description"] = text
    for name in ("t", "follower", "leader", "axis"):
        if not f[name].is_scale:
            f[name].make_scale("time" if name == "t" else name)
    period = params.get("log_dt_s")
    if period is not None:
        f.attrs["sampling_period_s"] = float(period)
        f["t"].attrs["sampling_period_s"] = float(period)
    by_axis = {"T": f["t"], "N": f["follower"], "M": f["leader"], 3: f["axis"]}
    for name, ds in f.items():
        axes = _AXES.get(name)
        if name in LABELS or name == "t" or axes is None:
            continue
        for k, axis in enumerate(axes):
            scale = by_axis[axis]
            if not any(s == scale for s in ds.dims[k].values()):
                ds.dims[k].attach_scale(scale)


def _hdf5_image(result: Result) -> bytes:
    """The whole result.h5 in memory: HDF5 never writes to a disk that may fill up (a
    full disk then fails in one ordinary ``write`` instead of inside the HDF5 library)."""
    buffer = io.BytesIO()
    with h5py.File(buffer, "w") as f:
        _write_header(f, result)
        for name, arr in result.arrays.items():
            data, attrs = _stored(arr)
            ds = f.create_dataset(
                name, data=data, compression="gzip", compression_opts=4, shuffle=True
            )
            _describe(ds, name)
            ds.attrs.update(attrs)
        _annotate(f, result.params)
    return buffer.getvalue()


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
                    _write_header(f, self)
        else:
            write_bytes_atomic(directory / RESULT_FILE, _hdf5_image(self))
        write_text_atomic(directory / METRICS_FILE, strict_json(self.metrics, indent=2) + "\n")


class _LazyArrays(Mapping):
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
            except (OSError, ValueError) as exc:
                why = f"{self._path}: dataset '{name}' unreadable ({exc})"
                raise ResultFileError(why) from None
        return self._cache[name]

    def __iter__(self):
        return iter(self._shapes)

    def __len__(self) -> int:
        return len(self._shapes)


#: Expected dataset shapes by their axes: T samples, N followers, M leaders.
_AXES = {
    **dict.fromkeys(("t",), ("T",)),
    **dict.fromkeys(
        (
            "x",
            "v",
            "u",
            "u_nominal",
            "a",
            "x_desired",
            "v_desired",
            "delta",
            "delta_hat",
            "vhat_desired",
        ),
        ("T", "N", 3),
    ),  # fmt: skip
    **dict.fromkeys(("leader_p", "leader_q"), ("T", "M", 3)),
    **dict.fromkeys(
        (
            "qp_modified",
            "qp_infeasible",
            "thrust",
            "wall_margin",
            "obstacle_margin",
            "pair_margin",
            "nearest_follower",
        ),
        ("T", "N"),
    ),  # fmt: skip
    "attitude": ("T", "N", 3, 3),
    **dict.fromkeys(("follower", "follower_name"), ("N",)),
    **dict.fromkeys(("leader", "leader_name"), ("M",)),
    "axis": (3,),
}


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
                if not isinstance(f[key], h5py.Dataset):
                    raise ResultFileError(f"{path}: '{key}' is not a dataset")
                shapes[key] = (tuple(f[key].shape), f[key].dtype.itemsize)
    except ResultFileError:
        raise
    except (OSError, ValueError, RuntimeError) as exc:
        raise ResultFileError(f"{path}: not a readable HDF5 result ({exc})") from None
    _check_shapes(path, shapes, params)
    arrays = _LazyArrays(path, {k: v[0] for k, v in shapes.items() if k not in LABELS})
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
        axes = _AXES.get(key)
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


def scenario_params(scenario) -> dict:
    """What a result records of the scenario's design (for figures and comparisons)."""
    cfg = scenario.config
    return {
        "safe_distance_m": cfg.safety.safe_distance_m,
        "downwash_scale": cfg.safety.downwash_scale,
        "alpha": scenario.alpha.tolist(),
        "safety_enabled": cfg.safety.enabled,
        "input_form": cfg.safety.input_form,
        "n_followers": scenario.n_followers,
        "log_dt_s": float(scenario.log_every * scenario.dt),
        "n_leaders": scenario.graph.n_leaders,
        "gravity": cfg.team.gravity,
        "ecbf_gains": scenario.ecbf_gains.tolist(),
        "plant": scenario.config.plant,
        "walls": [w.model_dump(exclude_none=True) for w in cfg.safety.walls],
        "obstacles": [o.model_dump() for o in cfg.safety.obstacles],
    }


#: Above this many bytes of result arrays, :func:`simulate` streams them to a file as it
#: runs instead of holding them (memory then stays bounded by the engine's buffer).
STREAM_RESULT_BYTES = 2 * 2**30


def result_bytes(scenario) -> int:
    """Bytes the result arrays of a whole run would take in memory."""
    from .checks import _LOG_BYTES_PER_FOLLOWER

    samples = int(scenario.steps) // int(scenario.log_every) + 1
    return samples * scenario.n_followers * _LOG_BYTES_PER_FOLLOWER


def result_arrays(scenario, log) -> dict[str, np.ndarray]:
    """The datasets of result.h5 for a block of logged samples (the whole log, or one
    chunk of a streamed one): the log's series and what follows from them and the scenario
    (a_i, x_id and v_id of (22), the leaders, the true Delta)."""
    t = log.t
    p, q, _ = evaluate_leaders(scenario.maneuver, t)
    weights = scenario.graph.weights
    gravity = np.array([0.0, 0.0, -scenario.config.team.gravity])
    arrays = {
        "t": t,
        "x": log.x,
        "v": log.v,
        "u": log.u,
        "u_nominal": log.u_nominal,
        "a": log.u + gravity,
        "x_desired": np.einsum("nm,tmk->tnk", weights, p),
        "v_desired": np.einsum("nm,tmk->tnk", weights, q),
        "leader_p": p,
        "leader_q": q,
        "delta": total_disturbance(scenario.disturbance, scenario.fan, t, log.x),
        "delta_hat": log.delta_hat,
        "vhat_desired": log.vhat,
        "pair_margin": log.pair_margin,
        "nearest_follower": log.nearest_follower + 1,
        "qp_modified": log.modified,
        "qp_infeasible": log.infeasible,
    }
    if scenario.vehicle is not None:
        arrays["attitude"] = log.R
        arrays["thrust"] = log.thrust
    if len(scenario.barriers):
        arrays["wall_margin"] = log.wall_margin
        arrays["obstacle_margin"] = log.obstacle_margin
    return arrays


class _StreamWriter:
    """The engine's sink for a streamed run: each chunk's result arrays appended to
    resizable, chunked, compressed datasets of an HDF5 file on disk."""

    def __init__(self, scenario, path: Path):
        self.scenario = scenario
        self.path = path
        self.file = h5py.File(path, "w")
        self.samples = 0

    def __call__(self, log, first: int) -> None:
        assert first == self.samples, "chunks arrive in order"
        arrays = result_arrays(self.scenario, log)
        rows = len(log.t)
        for name, arr in arrays.items():
            arr, attrs = _stored(arr)
            if name not in self.file:
                per_row = max(1, arr[0].nbytes) if rows else 1
                chunk_rows = max(1, min(rows, (1 << 20) // per_row))  # ~1 MB chunks
                ds = self.file.create_dataset(
                    name, shape=(0, *arr.shape[1:]), maxshape=(None, *arr.shape[1:]),
                    dtype=arr.dtype, chunks=(chunk_rows, *arr.shape[1:]),
                    compression="gzip", compression_opts=4, shuffle=True,
                )  # fmt: skip
                _describe(ds, name)
                ds.attrs.update(attrs)
            ds = self.file[name]
            ds.resize(self.samples + rows, axis=0)
            ds[self.samples :] = arr
        self.samples += rows

    def close(self) -> None:
        self.file.close()


def _remove(path: Path) -> None:
    with contextlib.suppress(OSError):
        os.unlink(path)


def simulate(
    scenario,
    progress: Callable[[float], None] | None = None,
    on_compile: Callable[[], None] | None = None,
    stream: bool | None = None,
    stream_dir: str | Path | None = None,
    stream_buffer_samples: int | None = None,
) -> Result:
    """Simulate a scenario.

    Parameters
    ----------
    scenario : Scenario
        From :func:`safehull.load_scenario`.
    progress : callable(fraction), optional
        Called after each chunk of the compiled loop.
    on_compile : callable(), optional
        Called once before compiling, when nothing is cached yet.
    stream : bool, optional
        Stream the result arrays to an HDF5 file while running (memory bounded by the
        engine's buffer, ~64 MB) instead of holding them. Default: when they would take
        more than STREAM_RESULT_BYTES.
    stream_dir : folder for the streamed file (a hidden name; default the system's
        temporary folder). On the run folder's file system, saving links it, no copy.
    stream_buffer_samples : samples per streamed chunk (default: ~64 MB of them)

    Returns
    -------
    Result
        Deterministic: the same scenario gives identical arrays on the same machine,
        streamed or not.
    """
    if stream is None:
        stream = result_bytes(scenario) > STREAM_RESULT_BYTES
    if scenario.plant == "rotorpy":
        from .peer import run_peer  # RotorPy is an optional extra

        run = run_peer(scenario, progress=progress, on_compile=on_compile)
        stream = False
    elif not stream:
        run = run_engine(scenario, progress=progress, on_compile=on_compile)
    else:
        return _simulate_streamed(scenario, progress, on_compile, stream_dir, stream_buffer_samples)
    arrays = result_arrays(scenario, run.log)
    metrics = compute_metrics(scenario, run, arrays)
    params = scenario_params(scenario)
    return Result(scenario.name, scenario.text, arrays, metrics, params)


def _simulate_streamed(scenario, progress, on_compile, stream_dir, buffer_samples) -> Result:
    import tempfile
    import weakref

    folder = Path(stream_dir) if stream_dir is not None else Path(tempfile.gettempdir())
    path = folder / f".safehull-stream-{os.getpid()}-{uuid.uuid4().hex[:8]}.h5"
    writer = _StreamWriter(scenario, path)
    try:
        run = run_engine(scenario, progress=progress, on_compile=on_compile, sink=writer,
                         buffer_samples=buffer_samples)  # fmt: skip
        if writer.samples == 0:  # no sample at all: the datasets still exist, empty
            from .recorder import empty_log

            writer(empty_log(0, scenario.n_followers), 0)
        metrics = compute_metrics(scenario, run, writer.file)
        params = scenario_params(scenario)
        result = Result(scenario.name, scenario.text, {}, metrics, params, streamed_file=path)
        _write_header(writer.file, result)
        _annotate(writer.file, params)
        shapes = {name: tuple(writer.file[name].shape) for name in writer.file
                  if name not in LABELS}  # fmt: skip
        writer.close()
    except BaseException:
        writer.close()
        _remove(path)
        raise
    result.arrays = _LazyArrays(path, shapes)
    weakref.finalize(result, _remove, path)
    return result
