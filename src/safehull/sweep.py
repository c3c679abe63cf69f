"""Studies of many runs: ``safehull sweep SPEC.toml``.

A sweep varies any scenario keys (the ``--set`` keys) over a grid, random draws, or both
(each grid point with every draw), runs every resulting scenario, and keeps one row of
metrics per run::

    scenario = "paper-ecbf"                # a shipped name, or a path beside the spec (or a
                                           # list of them: every run on each, a column)
    set = { "time.horizon_s" = 30.0 }      # fixed for every run
    metrics = ["min_safety_margin_m", "collision_steps"]   # optional: default every scalar

    [grid]
    seed = [0, 1, 2]
    "safety.alpha" = [4.0, 5.0, 6.0]

    [random]
    draws = 100
    seed = 0
    "safety.safe_distance_m" = { uniform = [0.4, 0.6] }
    "nominal.k3" = { choice = [1.0, 2.0] }
    "observers.fto_k2" = { integers = [2, 6] }

Runs go to Dask: a LocalCluster with one single-threaded worker process per core by
default, or an existing cluster (``--scheduler ADDRESS``); ``--workers 0`` runs them here,
one after the other. Every finished run is written at once, atomically, as one Parquet
file ``runs/<key>.parquet`` (the key: a hash of the resolved scenario), so a sweep killed
half-way resumes where it stopped and never runs a scenario twice; a run whose worker
dies is run again elsewhere (Dask reschedules lost tasks; a task raising is retried twice).
At the end ``metrics.parquet`` holds every row (the varied keys as columns, then the
metrics), ``sweep.json`` the counts, and two figures the distribution of the safety
margin and the probability of a violation (a pair below D_s) against each varied key.

A scenario a draw makes invalid is a row with ``status = "invalid"`` and the reason, not
a crash; so is a run that raises (``status = "error"``).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import os
import sys
import time
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from safehull.config.errors import ScenarioError
from safehull.views.sweep_figures import sweep_figures

#: The columns every row has, before the varied keys and the metrics.
ROW_KEYS = ("key", "status", "error", "wall_s", "scenario")
#: Fault injection for the tests: the run with this key kills its worker process the first
#: time it is tried (a marker file beside the runs says it was).
CRASH_ENV = "SAFEHULL_SWEEP_CRASH_KEY"


def _problem(key: str, reason: str, source: str):
    return ScenarioError([(key, reason)], source)


def load_spec(path: str | Path) -> dict:
    """Read and check a sweep spec.

    Returns
    -------
    dict with ``scenario`` (name or resolved path; the list when several), ``scenarios``
    (always a list), ``fixed`` overrides, ``runs`` (a list of override dicts, one per run,
    varied keys only), ``run_scenarios`` (each run's scenario), ``varied`` (the varied
    keys) and ``metrics`` (None: every scalar).

    Raises
    ------
    ScenarioError
        One ``(key, reason)`` per problem.
    """
    path = Path(path)
    source = str(path)
    try:
        spec = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise _problem("(file)", f"cannot read: {exc}", source) from None
    except tomllib.TOMLDecodeError as exc:
        raise _problem("(file)", f"not valid TOML: {exc}", source) from None
    problems = []
    known = {"scenario", "set", "metrics", "grid", "random"}
    for key in sorted(set(spec) - known):
        problems.append((key, f"unknown key (expected {', '.join(sorted(known))})"))
    named = spec.get("scenario")
    listed = named if isinstance(named, list) else [named]
    scenarios = []
    if not listed or not all(isinstance(n, str) for n in listed) or len(set(listed)) < len(listed):
        problems.append(("scenario", "a shipped scenario name or a .toml path is needed (or a "
                                     "list of different ones)"))  # fmt: skip
    else:
        for name in listed:
            if name.endswith(".toml") and not Path(name).is_absolute():
                name = str(path.parent / name)
            scenarios.append(name)
    fixed = spec.get("set", {})
    if not isinstance(fixed, dict):
        problems.append(("set", "a table of KEY = value"))
        fixed = {}
    metrics = spec.get("metrics")
    if metrics is not None and not (
        isinstance(metrics, list) and all(isinstance(m, str) for m in metrics)
    ):
        problems.append(("metrics", "a list of metric names"))
    grid = spec.get("grid", {})
    axes = []
    for key, values in grid.items() if isinstance(grid, dict) else []:
        if not isinstance(values, list) or not values:
            problems.append((f"grid.{key}", "a non-empty list of values"))
        else:
            axes.append((key, values))
    if not isinstance(grid, dict):
        problems.append(("grid", "a table of KEY = [values]"))
    draws = []
    random = spec.get("random")
    if random is not None:
        draws = _draws(random, problems)
    if not axes and random is None:
        problems.append(("grid", "give [grid] or [random] (or both): nothing is varied"))
    if problems:
        raise ScenarioError(problems, source)
    points = [dict(zip([k for k, _ in axes], combo, strict=True))
              for combo in itertools.product(*[v for _, v in axes])] or [{}]  # fmt: skip
    each = [p | d for p in points for d in (draws or [{}])]
    runs = [run for _ in scenarios for run in each]
    run_scenarios = [name for name in scenarios for _ in each]
    varied = [k for k, _ in axes] + [k for k in (random or {}) if k not in ("draws", "seed")]
    return {"scenario": scenarios[0] if len(scenarios) == 1 else scenarios,
            "scenarios": scenarios, "fixed": fixed, "runs": runs,
            "run_scenarios": run_scenarios, "varied": varied, "metrics": metrics}  # fmt: skip


def _draws(random, problems) -> list[dict]:
    if not isinstance(random, dict):
        problems.append(("random", "a table"))
        return []
    count = random.get("draws")
    if not isinstance(count, int) or count < 1:
        problems.append(("random.draws", "a positive number of draws"))
        return []
    rng = np.random.default_rng(random.get("seed", 0))
    columns = {}
    for key, law in random.items():
        if key in ("draws", "seed"):
            continue
        where = f"random.{key}"
        if not isinstance(law, dict) or len(law) != 1:
            problems.append((where, "one of {uniform = [a, b]}, {integers = [a, b]}, "
                                    "{choice = [...]}"))  # fmt: skip
            continue
        ((kind, args),) = law.items()
        if kind == "uniform" and _pair(args) and args[0] < args[1]:
            columns[key] = rng.uniform(args[0], args[1], count).tolist()
        elif kind == "integers" and _pair(args) and all(isinstance(a, int) for a in args) \
                and args[0] <= args[1]:  # fmt: skip
            columns[key] = rng.integers(args[0], args[1], count, endpoint=True).tolist()
        elif kind == "choice" and isinstance(args, list) and args:
            columns[key] = [args[int(k)] for k in rng.integers(0, len(args), count)]
        else:
            problems.append((where, f"bad {kind!r}: uniform = [a, b] with a < b, integers = "
                                    "[a, b], choice = [values]"))  # fmt: skip
    return [{k: v[d] for k, v in columns.items()} for d in range(count)]


def _pair(args) -> bool:
    return (
        isinstance(args, list)
        and len(args) == 2
        and all(isinstance(a, int | float) and not isinstance(a, bool) for a in args)
    )


def run_key(scenario: str, overrides: dict) -> str:
    """The run's key: a hash of the scenario and every override (the resolved scenario's
    identity; the same run in another sweep has the same key)."""
    text = json.dumps([str(scenario), sorted(overrides.items())], sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def run_one(scenario: str, overrides: dict, varied: dict, metrics, crash_marker=None) -> dict:
    """One run of a sweep, in a worker: its row (never raises for a bad scenario)."""
    from safehull.run import simulate
    from safehull.scenario.build import load_scenario

    key = run_key(scenario, overrides)
    if os.environ.get(CRASH_ENV) == key and crash_marker and not Path(crash_marker).exists():
        Path(crash_marker).write_text("crashed once\n")
        os._exit(17)  # a worker dying mid-run (fault injection for the tests)
    row: dict[str, Any] = {"key": key, "status": "ok", "error": None, "wall_s": 0.0,
                           "scenario": Path(scenario).stem}  # fmt: skip
    row |= {f"set:{k}": v for k, v in varied.items()}
    began = time.perf_counter()
    try:
        # One thread a run: the sweep already runs one worker process per core.
        result = simulate(load_scenario(scenario, overrides), threads=1)
    except ScenarioError as exc:
        row["status"], row["error"] = "invalid", str(exc)[:500]
        return row
    except Exception as exc:  # noqa: BLE001 - a run's failure is its row, not the sweep's
        row["status"], row["error"] = "error", f"{type(exc).__name__}: {exc}"[:500]
        return row
    row["wall_s"] = time.perf_counter() - began
    for name, value in result.metrics.items():
        if metrics is not None and name not in metrics:
            continue
        if isinstance(value, bool | int | float | str) or value is None:
            row[name] = value
    if result.metrics.get("status") not in (None, "ok"):
        row["status"] = str(result.metrics["status"])
    return row


def _write_row(row: dict, folder: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.Table.from_pylist([{k: _cell(v) for k, v in row.items()}])
    target = folder / f"{row['key']}.parquet"
    tmp = folder / f".{row['key']}.{os.getpid()}.tmp"
    pq.write_table(table, tmp)
    os.replace(tmp, target)


def _cell(value):
    # Parquet cells are scalars: a list or table value (a varied key's TOML value) as text
    return value if isinstance(value, bool | int | float | str) or value is None else str(value)


def done_keys(folder: Path) -> set[str]:
    return {p.stem for p in folder.glob("*.parquet")}


#: What sweep_metrics.png shows when a spec lists no metrics.
FIGURE_METRICS = ("min_safety_margin_m", "containment_error_final_max_m", "qp_modified_fraction",
                  "qp_infeasible_steps")  # fmt: skip


def run_sweep(
    spec_path, out, workers: int | None = None, scheduler: str | None = None,
    progress=None, dashboard: str | None = None, on_dashboard=None,
) -> dict:  # fmt: skip
    """Run (or resume) a sweep; returns its counts (also in ``out/sweep.json``).

    Parameters
    ----------
    spec_path : the spec (module docstring); out : the sweep's folder
    workers : Dask worker processes (default: the machine's cores); 0: run here, serially
    scheduler : address of an existing Dask scheduler (then ``workers`` is not used)
    progress : called with (done, total, eta_s) after each run
    dashboard : where the local cluster serves Dask's dashboard (e.g. ":8787"; needs
        bokeh); None: no dashboard
    on_dashboard : called with the dashboard's address once the cluster is up (a local
        one with ``dashboard``, or the scheduler's own)
    """
    spec = load_spec(spec_path)
    _check_base(spec, str(spec_path))
    out = Path(out)
    folder = out / "runs"
    folder.mkdir(parents=True, exist_ok=True)
    unique = {}
    for scenario, overrides in zip(spec["run_scenarios"], spec["runs"], strict=True):
        full = dict(spec["fixed"]) | overrides
        unique[run_key(scenario, full)] = (scenario, full, overrides)
    already = done_keys(folder) & set(unique)
    pending = [(k, sc, f, v) for k, (sc, f, v) in unique.items() if k not in already]
    total = len(unique)
    counts = {"runs": total, "already_done": len(already), "ran": 0, "ok": 0,
              "unsafe": 0, "invalid": 0, "error": 0, "other": 0}  # fmt: skip
    marker = str(out / ".crashed-once")
    began = time.perf_counter()

    def finished(row):
        _write_row(row, folder)
        counts["ran"] += 1
        status = row["status"]
        counts[status if status in ("ok", "unsafe", "invalid", "error") else "other"] += 1
        if progress is not None:
            rate = (time.perf_counter() - began) / counts["ran"]
            progress(len(already) + counts["ran"], total, rate * (len(pending) - counts["ran"]))

    args = [(sc, f, v, spec["metrics"], marker) for _, sc, f, v in pending]
    if workers == 0 and scheduler is None:
        for a in args:
            finished(run_one(*a))
    elif pending:
        _run_on_dask(args, workers, scheduler, finished, dashboard, on_dashboard)
    rows = _collect(folder, set(unique))
    counts["rows"] = len(rows)
    sweep_figures(rows, spec["varied"], out, spec.get("metrics") or FIGURE_METRICS)
    (out / "sweep.json").write_text(json.dumps(counts | {"varied": spec["varied"]}, indent=1))
    return counts


def _check_base(spec: dict, source: str) -> None:
    """Each scenario with the fixed overrides must load: a typo there would make every run
    an invalid row."""
    from safehull.scenario.build import load_scenario

    problems = []
    for scenario in spec["scenarios"]:
        try:
            load_scenario(scenario, dict(spec["fixed"]))
        except ScenarioError as exc:
            problems += [(f"scenario ({scenario}): {k}", r) for k, r in exc.problems]
        except (OSError, ValueError) as exc:
            problems.append((f"scenario ({scenario})", str(exc)))
    if problems:
        raise ScenarioError(problems, source)


def _run_on_dask(args, workers, scheduler, finished, dashboard=None, on_dashboard=None) -> None:
    from dask.distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler is None:
        cluster = LocalCluster(
            n_workers=workers or os.cpu_count() or 1, threads_per_worker=1, processes=True,
            dashboard_address=dashboard,
        )  # fmt: skip
    client = Client(cluster if cluster is not None else scheduler)
    try:
        link = client.dashboard_link if (dashboard or scheduler) else None
        if link and on_dashboard is not None:
            on_dashboard(link)
        futures = [client.submit(run_one, *a, pure=False, retries=2) for a in args]
        for future in as_completed(futures):
            finished(future.result())
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _collect(folder: Path, keys: set[str]):
    import pyarrow as pa
    import pyarrow.parquet as pq

    tables = [pq.read_table(folder / f"{k}.parquet") for k in sorted(keys)
              if (folder / f"{k}.parquet").exists()]  # fmt: skip
    if not tables:
        return []
    table = pa.concat_tables(tables, promote_options="permissive")
    pq.write_table(table, folder.parent / ".metrics.parquet.tmp")
    os.replace(folder.parent / ".metrics.parquet.tmp", folder.parent / "metrics.parquet")
    return table.to_pylist()


def print_progress(done: int, total: int, eta_s: float) -> None:
    width = 30
    filled = int(width * done / max(total, 1))
    sys.stderr.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {done}/{total} "
                     f"ETA {eta_s:5.0f} s")  # fmt: skip
    if done == total:
        sys.stderr.write("\n")
    sys.stderr.flush()
