"""Result of a run: arrays, metrics, and their files (HDF5 + JSON), written atomically."""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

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
    "margin": "m",
    "pairs": "1 (1-based follower numbers)",
    "qp_modified": "1",
    "qp_infeasible": "1",
    "attitude": "1 (rotation matrix, body to world)",
    "thrust": "N",
}

DESCRIPTIONS = {
    "t": "sample times",
    "x": "follower positions (T, N, 3), world ENU",
    "v": "follower velocities (T, N, 3)",
    "u": "applied input u_i* (T, N, 3) of (2), includes gravity compensation",
    "u_nominal": "nominal input u_bar_i (41)",
    "a": "commanded acceleration a_i = u_i + g_bar",
    "x_desired": "x_id of (22) (global truth, for evaluation only)",
    "v_desired": "v_id = d/dt x_id",
    "leader_p": "leader positions (T, M, 3)",
    "leader_q": "leader velocities (T, M, 3)",
    "delta": "true lumped disturbance Delta_i",
    "delta_hat": "ESO estimate Delta_hat_i (17)",
    "vhat_desired": "FTO estimate v_hat_id (24)",
    "margin": "||Lambda^-1 x_ij|| - D_s per follower pair (T, P)",
    "pairs": "follower pairs of the margin columns (P, 2)",
    "qp_modified": "the filter changed u_bar_i at this sample (T, N)",
    "qp_infeasible": "the QP was infeasible at this sample (T, N)",
    "attitude": "rigid body: attitude R_i (T, N, 3, 3)",
    "thrust": "rigid body: collective thrust command f_i (T, N)",
}


@contextlib.contextmanager
def atomic_path(target: Path) -> Iterator[Path]:
    """Yield a temporary path beside ``target``; move it over ``target`` on success.

    Readers never see a half-written file and a crash leaves any old file intact.
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_text_atomic(target: Path, text: str) -> None:
    with atomic_path(target) as tmp:
        Path(tmp).write_text(text)


@dataclass
class Result:
    """A finished run.

    Attributes
    ----------
    scenario_name : str
    scenario_text : str, the TOML it ran
    arrays : dict of name -> ndarray (see ``UNITS`` / ``DESCRIPTIONS``)
    metrics : dict, as in metrics.json
    """

    scenario_name: str
    scenario_text: str
    arrays: dict[str, np.ndarray]
    metrics: dict
    params: dict = field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.arrays[name]

    def save(self, directory: str | Path, figures: bool = True) -> Path:
        """Write result.h5, metrics.json and (optionally) the figures into ``directory``.

        Returns
        -------
        Path of the directory.
        """
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        with atomic_path(directory / RESULT_FILE) as tmp, h5py.File(tmp, "w") as f:
            f.attrs["scenario_name"] = self.scenario_name
            f.attrs["scenario_toml"] = self.scenario_text
            f.attrs["metrics_json"] = json.dumps(self.metrics)
            f.attrs["params_json"] = json.dumps(self.params)
            from . import __version__

            f.attrs["safehull_version"] = __version__
            for name, arr in self.arrays.items():
                ds = f.create_dataset(
                    name, data=arr, compression="gzip", compression_opts=4, shuffle=True
                )
                ds.attrs["units"] = UNITS.get(name, "")
                ds.attrs["description"] = DESCRIPTIONS.get(name, "")
        write_text_atomic(directory / METRICS_FILE, json.dumps(self.metrics, indent=2) + "\n")
        if figures:
            from .figures import save_figures

            save_figures(self, directory)
        return directory


def load_result(directory: str | Path) -> Result:
    """Read a result directory written by :meth:`Result.save`."""
    directory = Path(directory)
    path = directory / RESULT_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{directory}: no {RESULT_FILE} (not a safehull run directory)")
    with h5py.File(path, "r") as f:
        arrays = {name: f[name][()] for name in f}
        name = str(f.attrs["scenario_name"])
        text = str(f.attrs["scenario_toml"])
        metrics = json.loads(f.attrs["metrics_json"])
        params = json.loads(f.attrs.get("params_json", "{}"))
    return Result(name, text, arrays, metrics, params)


def simulate(
    scenario,
    progress: Callable[[float], None] | None = None,
    on_compile: Callable[[], None] | None = None,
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

    Returns
    -------
    Result
        Deterministic: the same scenario gives identical arrays on the same machine.
    """
    run = run_engine(scenario, progress=progress, on_compile=on_compile)
    log = run.log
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
        "margin": log.margin,
        "pairs": (run.pairs + 1).astype(np.int64),
        "qp_modified": log.modified,
        "qp_infeasible": log.infeasible,
    }
    if scenario.vehicle is not None:
        arrays["attitude"] = log.R
        arrays["thrust"] = log.thrust
    metrics = compute_metrics(scenario, run, arrays)
    cfg = scenario.config
    params = {
        "safe_distance_m": cfg.safety.safe_distance_m,
        "downwash_scale": cfg.safety.downwash_scale,
        "alpha": scenario.alpha.tolist(),
        "safety_enabled": cfg.safety.enabled,
        "input_form": cfg.safety.input_form,
        "n_followers": scenario.n_followers,
        "n_leaders": scenario.graph.n_leaders,
        "gravity": cfg.team.gravity,
        "ecbf_gains": scenario.ecbf_gains.tolist(),
        "plant": scenario.config.plant,
    }
    return Result(scenario.name, scenario.text, arrays, metrics, params)
