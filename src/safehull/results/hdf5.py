"""result.h5's layout: units, descriptions and axes of every dataset, dimension scales and
names, how booleans are stored, the header attributes."""

from __future__ import annotations

import io

import h5py
import numpy as np

from safehull._textio import strict_json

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


def write_header(f: h5py.File, result) -> None:
    from safehull._version import __version__

    f.attrs["scenario_name"] = result.scenario_name
    f.attrs["scenario_toml"] = result.scenario_text
    f.attrs["metrics_json"] = strict_json(result.metrics)
    f.attrs["params_json"] = strict_json(result.params)
    f.attrs["safehull_version"] = __version__


def describe_dataset(ds, name: str) -> None:
    ds.attrs["units"] = UNITS.get(name, "")
    ds.attrs["description"] = DESCRIPTIONS.get(name, "")


#: Datasets that label the axes of the others (HDF5 dimension scales and names): in the
#: file for any reader (MATLAB, xarray), not among a Result's arrays.
LABELS = ("follower", "leader", "axis", "follower_name", "leader_name")


def stored_form(arr: np.ndarray) -> tuple[np.ndarray, dict]:
    """An array as stored: booleans as uint8 marked MATLAB_class = "logical" (so MATLAB
    reads a logical; h5py's own boolean type is an enum MATLAB reads as strings)."""
    arr = np.asarray(arr)
    if arr.dtype == np.bool_:
        return arr.astype(np.uint8), {"MATLAB_class": "logical"}
    return arr, {}


def annotate_axes(f: h5py.File, params: dict) -> None:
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
        axes = DATASET_AXES.get(name)
        if name in LABELS or name == "t" or axes is None:
            continue
        for k, axis in enumerate(axes):
            scale = by_axis[axis]
            if not any(s == scale for s in ds.dims[k].values()):
                ds.dims[k].attach_scale(scale)


def hdf5_image(result) -> bytes:
    """The whole result.h5 in memory: HDF5 never writes to a disk that may fill up (a
    full disk then fails in one ordinary ``write`` instead of inside the HDF5 library)."""
    buffer = io.BytesIO()
    with h5py.File(buffer, "w") as f:
        write_header(f, result)
        for name, arr in result.arrays.items():
            data, attrs = stored_form(arr)
            ds = f.create_dataset(
                name, data=data, compression="gzip", compression_opts=4, shuffle=True
            )
            describe_dataset(ds, name)
            ds.attrs.update(attrs)
        annotate_axes(f, result.params)
    return buffer.getvalue()


#: Expected dataset shapes by their axes: T samples, N followers, M leaders.
DATASET_AXES = {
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
