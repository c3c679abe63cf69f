"""simulate(): a Scenario through the simulator into a Result (the result arrays derived from
the log, the metrics; streamed to a file for large runs)."""

from __future__ import annotations

import contextlib
import os
import uuid
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np

from safehull.leaders import evaluate_leaders
from safehull.metrics.run import compute_metrics
from safehull.plant.disturbance import total_disturbance
from safehull.results.hdf5 import (
    LABELS,
    annotate_axes,
    describe_dataset,
    stored_form,
    write_header,
)
from safehull.results.result import LazyArrays, Result
from safehull.sim.drive import run_engine
from safehull.sim.threads import run_threads


def scenario_params(scenario) -> dict:
    """What a result records of the scenario's design (for figures and comparisons)."""
    return {
        "safe_distance_m": scenario.safe_distance,
        "downwash_scale": scenario.downwash_scale,
        "alpha": scenario.alpha.tolist(),
        "safety_enabled": scenario.safety_enabled,
        "input_form": scenario.input_form,
        "n_followers": scenario.n_followers,
        "log_dt_s": scenario.log_dt,
        "n_leaders": scenario.graph.n_leaders,
        "gravity": scenario.gravity,
        "ecbf_gains": scenario.ecbf_gains.tolist(),
        "plant": scenario.plant,
        "walls": scenario.wall_specs,
        "obstacles": scenario.obstacle_specs,
    }


#: Above this many bytes of result arrays, :func:`simulate` streams them to a file as it
#: runs instead of holding them (memory then stays bounded by the engine's buffer).
STREAM_RESULT_BYTES = 2 * 2**30


def result_bytes(scenario) -> int:
    """Bytes the result arrays of a whole run would take in memory."""
    return scenario.result_bytes


def team_arrays(scenario, log, delta: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """The datasets a simulation and a flight share, for logged samples: the log's series
    (``log`` has t, x, v, u, u_nominal, delta_hat, vhat, pair_margin, nearest_follower
    (0-based), modified, infeasible) and what follows from them and the scenario (a_i,
    x_id and v_id of (22), the leaders); the true Delta when given (a simulation knows it)."""
    t = log.t
    p, q, _ = evaluate_leaders(scenario.maneuver, t)
    weights = scenario.graph.weights
    gravity = np.array([0.0, 0.0, -scenario.gravity])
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
    }
    if delta is not None:
        arrays["delta"] = delta
    arrays.update({
        "delta_hat": log.delta_hat,
        "vhat_desired": log.vhat,
        "pair_margin": log.pair_margin,
        "nearest_follower": log.nearest_follower + 1,
        "qp_modified": log.modified,
        "qp_infeasible": log.infeasible,
    })  # fmt: skip
    return arrays


def result_arrays(scenario, log) -> dict[str, np.ndarray]:
    """The datasets of result.h5 for a block of logged samples (the whole log, or one
    chunk of a streamed one): :func:`team_arrays` with the true Delta, and the vehicles'
    attitude and thrust, the wall and obstacle margins where the scenario has them."""
    delta = total_disturbance(scenario.disturbance, scenario.fan, log.t, log.x)
    arrays = team_arrays(scenario, log, delta)
    if scenario.vehicle is not None:
        arrays["attitude"] = log.R
        arrays["thrust"] = log.thrust
    if len(scenario.barriers):
        arrays["wall_margin"] = log.wall_margin
        arrays["obstacle_margin"] = log.obstacle_margin
    return arrays


class StreamWriter:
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
            arr, attrs = stored_form(arr)
            if name not in self.file:
                per_row = max(1, arr[0].nbytes) if rows else 1
                chunk_rows = max(1, min(rows, (1 << 20) // per_row))  # ~1 MB chunks
                ds = self.file.create_dataset(
                    name, shape=(0, *arr.shape[1:]), maxshape=(None, *arr.shape[1:]),
                    dtype=arr.dtype, chunks=(chunk_rows, *arr.shape[1:]),
                    compression="gzip", compression_opts=4, shuffle=True,
                )  # fmt: skip
                describe_dataset(ds, name)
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


def shares_periods(scenario) -> bool:
    """Whether threads can share this scenario's control periods (sim.crew): not in
    lock-step with RotorPy, not with the team's centralized QP."""
    centralized = scenario.safety_enabled and scenario.safety_method == "centralized"
    return scenario.plant != "rotorpy" and not centralized


def simulate(
    scenario,
    progress: Callable[[float], None] | None = None,
    on_compile: Callable[[], None] | None = None,
    stream: bool | None = None,
    stream_dir: str | Path | None = None,
    stream_buffer_samples: int | None = None,
    threads: int | str | None = None,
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
    threads : threads that share each control period's laws, or ``"auto"`` (default
        ``$SAFEHULL_THREADS``, else auto: the usable cores for a team of
        ``sim.threads.FOLLOWERS_PER_THREAD`` followers a thread, else fewer, where their loop
        is compiled, else one; at most one per follower): the same result bit for bit,
        sooner for large teams (sim.crew). The RotorPy and centralized runs use one.

    Returns
    -------
    Result
        Deterministic: the same scenario gives identical arrays on the same machine,
        streamed or not.
    """
    threads = run_threads(threads, scenario.n_followers) if shares_periods(scenario) else 1
    if stream is None:
        stream = result_bytes(scenario) > STREAM_RESULT_BYTES
    if scenario.plant == "rotorpy":
        from safehull.sim.rotorpy_peer import run_peer  # RotorPy is an optional extra

        run = run_peer(scenario, progress=progress, on_compile=on_compile)
        stream = False
    elif scenario.safety_enabled and scenario.safety_method == "centralized":
        from safehull.sim.central import run_central  # the team's QP: one log in memory

        run = run_central(scenario, progress=progress, on_compile=on_compile)
    elif not stream:
        run = run_engine(scenario, progress=progress, on_compile=on_compile, threads=threads)
    else:
        return _simulate_streamed(scenario, progress, on_compile, stream_dir, stream_buffer_samples,
                                  threads)  # fmt: skip
    arrays = result_arrays(scenario, run.log)
    metrics = compute_metrics(scenario, run, arrays)
    params = scenario_params(scenario)
    return Result(scenario.name, scenario.text, arrays, metrics, params)


def _simulate_streamed(scenario, progress, on_compile, stream_dir, buffer_samples,
                       threads) -> Result:  # fmt: skip
    import tempfile
    import weakref

    folder = Path(stream_dir) if stream_dir is not None else Path(tempfile.gettempdir())
    path = folder / f".safehull-stream-{os.getpid()}-{uuid.uuid4().hex[:8]}.h5"
    writer = StreamWriter(scenario, path)
    try:
        run = run_engine(scenario, progress=progress, on_compile=on_compile, sink=writer,
                         buffer_samples=buffer_samples, threads=threads)  # fmt: skip
        if writer.samples == 0:  # no sample at all: the datasets still exist, empty
            from safehull.sim.recorder import empty_log

            writer(empty_log(0, scenario.n_followers), 0)
        metrics = compute_metrics(scenario, run, writer.file)
        params = scenario_params(scenario)
        result = Result(scenario.name, scenario.text, {}, metrics, params, streamed_file=path)
        write_header(writer.file, result)
        annotate_axes(writer.file, params)
        shapes = {name: tuple(writer.file[name].shape) for name in writer.file
                  if name not in LABELS}  # fmt: skip
        writer.close()
    except BaseException:
        writer.close()
        _remove(path)
        raise
    result.arrays = LazyArrays(path, shapes)
    weakref.finalize(result, _remove, path)
    return result
