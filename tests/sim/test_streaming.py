"""A result streamed to disk as it runs equals the in-memory result bit
for bit, keeps what a stopped run logged, and holds memory to the engine's buffer."""

from __future__ import annotations

import gc
import os
import tracemalloc

import h5py
import numpy as np
import pytest

import safehull
from safehull.results.result import load_result
from safehull.run import result_bytes, simulate
from safehull.sim import drive
from safehull.sim.drive import run_engine

#: Everything but the run's own timings must be equal.
TIMINGS = {"wall_time_s", "compile_time_s", "realtime_factor", "time_per_follower_period_us"}


def _same_result(a, b) -> None:
    assert set(a.arrays) == set(b.arrays)
    for name in a.arrays:
        x, y = np.asarray(a[name]), np.asarray(b[name])
        assert x.shape == y.shape and x.dtype == y.dtype, name
        assert np.array_equal(x, y, equal_nan=True), name
    differ = {k for k in a.metrics if a.metrics[k] != b.metrics[k]} - TIMINGS
    assert not differ, {k: (a.metrics[k], b.metrics[k]) for k in differ}


@pytest.mark.parametrize(
    "name, overrides",
    [
        ("paper-ecbf", {"time.horizon_s": 30.0}),
        # walls and obstacles: their margin columns start empty in every chunk
        ("corridor-walls", {"time.horizon_s": 12.0}),
    ],
)
def test_streamed_result_equals_the_in_memory_one(name, overrides, tmp_path):
    """Chunks of 37 samples (the run cut at other steps than the in-memory run's 50
    chunks): the same arrays, dtypes and metrics; saving links the streamed file into the
    run folder (no copy), which loads like any run; dropping the Result removes it."""
    scenario = safehull.load_scenario(name, overrides)
    whole = simulate(scenario)
    streamed = simulate(scenario, stream=True, stream_dir=tmp_path, stream_buffer_samples=37)
    _same_result(whole, streamed)
    source = streamed.streamed_file
    assert source.parent == tmp_path and source.name.startswith(".")
    with h5py.File(source) as f:
        assert f["x"].chunks is not None and f["x"].compression == "gzip"
    out = safehull.save_run(streamed, tmp_path / "run", figures=False)
    assert os.stat(out / "result.h5").st_ino == os.stat(source).st_ino  # a hard link
    _same_result(whole, load_result(out))
    del streamed
    gc.collect()
    assert not source.exists() and (out / "result.h5").exists()


def test_streamed_chunks_tile_the_log_exactly():
    """The sink sees consecutive, non-overlapping blocks of at most the buffer's samples,
    whose concatenation is the in-memory log (every field, bit for bit)."""
    scenario = safehull.load_scenario("paper-ecbf", {"time.horizon_s": 5.0})
    whole = run_engine(scenario)
    blocks = []

    def sink(log, first):
        assert first == sum(len(b.t) for b in blocks) and len(log.t) <= 13
        blocks.append(type(log)(*(np.array(a) for a in log)))

    run = run_engine(scenario, sink=sink, buffer_samples=13)
    assert run.log is None and run.samples == len(whole.log.t) == 501
    for field in whole.log._fields:
        joined = np.concatenate([getattr(b, field) for b in blocks])
        assert np.array_equal(joined, getattr(whole.log, field)), field


def test_a_chunk_from_anywhere_resumes_the_disturbance_exactly():
    """A random disturbance over 3.2 s (past three re-anchorings, RESYNC_STEPS = 1024):
    chunks that go on where the last stopped, and chunks started on phasors of unknown time
    (brought there from the last anchor) both give the one call's run bit for bit."""
    from safehull.sim.assemble import setup
    from safehull.sim.loop import RESYNC_STEPS, run_steps

    scenario = safehull.load_scenario(
        "paper-ecbf", {"time.horizon_s": 3.2, "disturbance.random": {"rms": [0.3, 0.2, 0.1]}}
    )
    steps = scenario.steps
    assert steps > 3 * RESYNC_STEPS

    def run(cuts, forget):
        clock, plant, world, team, state, log = setup(scenario)
        bounds = [0, *cuts, steps + 1]
        for k0, k1 in zip(bounds[:-1], bounds[1:], strict=True):
            if forget:
                world.oscillator.at_step[0] = -1
                world.oscillator.sin[:] = np.nan  # must not be read before the re-anchoring
            run_steps(k0, k1, clock, plant, world, team, state, log)
        return state, log

    one_state, one_log = run([], False)
    cuts = [7, 1023, 1024, 1500, 2049, 3000]
    for forget in (False, True):
        state, log = run(cuts, forget)
        for a, b in zip(one_state.plant, state.plant, strict=True):
            assert np.array_equal(a, b)
        assert np.array_equal(one_log.x, log.x) and np.array_equal(one_log.u, log.u)


def test_a_diverging_streamed_run_keeps_the_samples_before_divergence(tmp_path):
    """The unstable run of test_simulation: streamed, it stops at the same step with the
    same samples as the in-memory run."""
    scenario = safehull.load_scenario(
        "paper-nominal",
        {"time.control_dt_s": 0.1, "time.log_dt_s": 0.1, "observers.eso_bandwidth": 1.0,
         "nominal.k3": 40.0, "nominal.k4": 40.0, "time.horizon_s": 60.0},
    )  # fmt: skip
    whole = simulate(scenario)
    streamed = simulate(scenario, stream=True, stream_dir=tmp_path, stream_buffer_samples=4)
    assert streamed.metrics["status"] == "diverged"
    _same_result(whole, streamed)


def test_ctrl_c_during_a_streamed_run_keeps_what_was_streamed(tmp_path, monkeypatch):
    """Interrupted after the third chunk: status interrupted, and the file holds the
    samples up to the last finished chunk, equal to an uninterrupted run's."""
    scenario = safehull.load_scenario("paper-ecbf", {"time.horizon_s": 10.0})
    whole = simulate(scenario)
    real, calls = drive.run_steps, []

    def interrupted(*args):
        calls.append(args[1])
        if len(calls) == 5:  # the compiling call, then four chunks
            raise KeyboardInterrupt
        return real(*args)

    monkeypatch.setattr(drive, "run_steps", interrupted)
    streamed = simulate(scenario, stream=True, stream_dir=tmp_path, stream_buffer_samples=40)
    assert streamed.metrics["status"] == "interrupted"
    reached = calls[3]  # the end step of the last finished chunk
    kept = (reached - 1) // scenario.log_every + 1
    assert len(streamed["t"]) == kept
    for name in ("t", "x", "u", "pair_margin", "nearest_follower"):
        assert np.array_equal(np.asarray(streamed[name]), np.asarray(whole[name])[:kept]), name


def test_streaming_bounds_the_memory_a_run_takes(tmp_path, monkeypatch):
    """Traced allocations (numpy reports its buffers to tracemalloc), with the engine's
    buffer at 50 samples and the metrics' time slices at 64 KB: the in-memory run holds at
    least its whole result, growing with the horizon; streamed it holds a small part of
    it, and what it adds for a four times longer horizon is the time axis and per-sample
    reductions (O(T), ~24 bytes a sample), not the O(T N) series."""
    from safehull.metrics import run as metrics

    monkeypatch.setattr(metrics, "SLICE_BYTES", 64 * 1024)
    peaks, sizes = {}, {}
    for horizon in (60.0, 240.0):
        scenario = safehull.load_scenario("paper-ecbf", {"time.horizon_s": horizon})
        sizes[horizon] = result_bytes(scenario)
        simulate(scenario, stream=True, stream_dir=tmp_path)  # compiled and cached first
        for stream in (False, True):
            gc.collect()
            tracemalloc.start()
            result = simulate(scenario, stream=stream, stream_dir=tmp_path,
                              stream_buffer_samples=50)  # fmt: skip
            peaks[horizon, stream] = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
            del result
    for horizon, size in sizes.items():
        assert peaks[horizon, False] > 0.8 * size
    assert peaks[240.0, True] < 0.1 * sizes[240.0], (peaks, sizes)
    assert peaks[240.0, False] > 3 * peaks[60.0, False]
    growth = peaks[240.0, True] - peaks[60.0, True]
    assert growth < 0.05 * (sizes[240.0] - sizes[60.0]), peaks


def test_simulate_streams_by_itself_above_the_memory_threshold(tmp_path, monkeypatch):
    """Above STREAM_RESULT_BYTES simulate streams without being asked (into the system's
    temporary folder unless told): the CLI's run says so and skips the figures."""
    from safehull import run
    from safehull.cli.main import main

    monkeypatch.setattr(run, "STREAM_RESULT_BYTES", 1000)
    scenario = safehull.load_scenario("paper-ecbf", {"time.horizon_s": 2.0})
    assert result_bytes(scenario) > 1000
    assert simulate(scenario).streamed_file is not None
    out = tmp_path / "run"
    assert main(["run", "paper-ecbf", "--set", "time.horizon_s=2", "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["metrics.json", "result.h5"]
    assert load_result(out).metrics["status"] == "ok"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".safehull-stream")]
