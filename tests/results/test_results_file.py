"""result.h5 explains itself: dimension scales, names, the sampling
period, shapes in the descriptions, booleans MATLAB reads as logicals."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

import safehull
from safehull.results.hdf5 import DATASET_AXES, LABELS
from safehull.results.result import load_result
from safehull.run import simulate


def results_axes(name):
    return DATASET_AXES[name]


@pytest.mark.parametrize("stream", [False, True])
def test_every_axis_has_its_dimension_scale(tmp_path, stream):
    scenario = safehull.load_scenario("corridor-walls", {"time.horizon_s": 3.0})
    result = simulate(scenario, stream=stream, stream_dir=tmp_path, stream_buffer_samples=40)
    out = safehull.save_run(result, tmp_path / "run", figures=False)
    n, m = scenario.n_followers, scenario.graph.n_leaders
    with h5py.File(out / "result.h5") as f:
        assert f.attrs["sampling_period_s"] == pytest.approx(scenario.config.time.log_dt_s)
        assert list(f["follower"][()]) == list(range(1, n + 1))
        assert list(f["leader"][()]) == list(range(n + 1, n + m + 1))
        assert [a.decode() for a in f["axis"][()]] == ["x", "y", "z"]
        assert f["follower_name"][0].decode() == "follower 1"
        for name in ("t", "follower", "leader", "axis"):
            assert f[name].is_scale
        for name, ds in f.items():
            if name in LABELS or name == "t":
                continue
            assert ds.dims[0][0] == f["t"], name
            if ds.ndim >= 2:
                expected = f["leader"] if name.startswith("leader_") else f["follower"]
                assert ds.dims[1][0] == expected, name
            if ds.ndim >= 3:
                assert ds.dims[2][0] == f["axis"], name
            axes = {"T": "T", "N": "N", "M": "M", 3: "3"}
            shape = "(" + ", ".join(axes[a] for a in results_axes(name)) + ")"
            assert shape in ds.attrs["description"], (name, ds.attrs["description"])
        for name in ("qp_modified", "qp_infeasible"):
            assert f[name].dtype == np.uint8 and f[name].attrs["MATLAB_class"] == "logical"
    loaded = load_result(out)
    assert loaded["qp_modified"].dtype == np.bool_
    np.testing.assert_array_equal(loaded["qp_modified"], result["qp_modified"])
    assert set(loaded.arrays) == set(result.arrays)  # the labels are not data arrays
