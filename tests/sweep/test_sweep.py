"""Sweeps: specs checked by key, runs resumable without loss or
duplicates, Dask equal to serial, a dying worker costing no finished run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pyarrow")
pytest.importorskip("distributed")

import pyarrow.parquet as pq  # noqa: E402

from safehull.config.errors import ScenarioError
from safehull.sweep import CRASH_ENV, load_spec, run_key, run_sweep  # noqa: E402

SPEC = """
scenario = "paper-ecbf"
set = {{ "time.horizon_s" = {horizon} }}
metrics = ["min_safety_margin_m", "collision_steps", "qp_infeasible_steps"]
[grid]
"safety.alpha" = {alphas}
[random]
draws = {draws}
seed = 3
"safety.safe_distance_m" = {{ uniform = [0.4, 0.6] }}
"""


def _spec(tmp_path, horizon=4.0, alphas=(3.0, 6.0), draws=2, name="spec.toml"):
    path = tmp_path / name
    path.write_text(SPEC.format(horizon=horizon, alphas=list(alphas), draws=draws))
    return path


def _rows(out):
    return {r["key"]: r for r in pq.read_table(out / "metrics.parquet").to_pylist()}


def test_a_spec_is_expanded_and_checked_by_key(tmp_path):
    spec = load_spec(_spec(tmp_path, alphas=(1.0, 2.0, 3.0), draws=4))
    assert len(spec["runs"]) == 12 and spec["varied"] == ["safety.alpha", "safety.safe_distance_m"]
    again = load_spec(_spec(tmp_path, alphas=(1.0, 2.0, 3.0), draws=4, name="again.toml"))
    assert again["runs"] == spec["runs"]  # the draws are seeded
    assert all(0.4 <= r["safety.safe_distance_m"] <= 0.6 for r in spec["runs"])
    bad = tmp_path / "bad.toml"
    bad.write_text('scenario = "paper-ecbf"\ncolour = 1\n[random]\ndraws = 3\n'
                   '"nominal.k3" = { normal = [0, 1] }\n')  # fmt: skip
    with pytest.raises(ScenarioError) as err:
        load_spec(bad)
    keys = [k for k, _ in err.value.problems]
    assert "colour" in keys and "random.nominal.k3" in keys
    empty = tmp_path / "empty.toml"
    empty.write_text('scenario = "paper-ecbf"\n')
    with pytest.raises(ScenarioError, match="nothing is varied"):
        load_spec(empty)


def test_dask_with_two_workers_gives_the_serial_metrics_and_bad_draws_are_rows(tmp_path):
    spec = _spec(tmp_path)
    serial = run_sweep(spec, tmp_path / "serial", workers=0)
    served = []

    def fetch(link):  # the dashboard is up while the cluster runs
        import urllib.request

        with urllib.request.urlopen(link, timeout=60) as page:
            served.append((link, page.status))

    parallel = run_sweep(spec, tmp_path / "dask", workers=2, dashboard="127.0.0.1:0",
                         on_dashboard=fetch)  # fmt: skip
    assert serial["rows"] == parallel["rows"] == 4 and parallel["ok"] == 4
    assert len(served) == 1 and served[0][0].startswith("http://127.0.0.1:")
    assert served[0][1] == 200
    a, b = _rows(tmp_path / "serial"), _rows(tmp_path / "dask")
    assert a.keys() == b.keys()
    for key in a:
        assert a[key]["min_safety_margin_m"] == b[key]["min_safety_margin_m"]
        assert a[key]["set:safety.alpha"] == b[key]["set:safety.alpha"]
    assert (tmp_path / "dask" / "sweep_violation.png").stat().st_size > 5_000
    assert (tmp_path / "dask" / "sweep_metrics.png").stat().st_size > 5_000
    # a draw that makes the scenario invalid is a row saying why, not a crash
    invalid = tmp_path / "invalid.toml"
    invalid.write_text('scenario = "paper-ecbf"\nset = { "time.horizon_s" = 2.0 }\n'
                       '[grid]\n"safety.alpha" = [5.0, -1.0]\n')  # fmt: skip
    counts = run_sweep(invalid, tmp_path / "inv", workers=0)
    assert counts["invalid"] == 1 and counts["ok"] == 1 and counts["rows"] == 2
    bad = [r for r in _rows(tmp_path / "inv").values() if r["status"] == "invalid"]
    assert "safety.alpha" in bad[0]["error"]


def test_a_sweep_killed_half_way_resumes_without_loss_or_duplicates(tmp_path):
    spec = _spec(tmp_path, horizon=15.0, alphas=(2.0, 3.0, 4.0, 5.0), draws=4)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "safehull", "sweep", str(spec), "--out", str(out),
           "--workers", "0", "--quiet"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and proc.poll() is None:
        if len(list((out / "runs").glob("*.parquet"))) >= 3:
            break
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    kept = {p.stem for p in (out / "runs").glob("*.parquet")}
    assert 3 <= len(kept) < 16  # killed half-way
    assert not list((out / "runs").glob("*.tmp"))  # no torn file counted as a run
    counts = run_sweep(spec, out, workers=0)
    assert counts["already_done"] == len(kept) and counts["ran"] == 16 - len(kept)
    rows = _rows(out)
    assert len(rows) == 16 == counts["rows"] and len(pq.read_table(out / "metrics.parquet")) == 16
    assert json.loads((out / "sweep.json").read_text())["rows"] == 16


def test_a_worker_dying_mid_run_costs_no_finished_run(tmp_path, monkeypatch):
    spec_path = _spec(tmp_path)
    spec = load_spec(spec_path)
    victim = run_key(spec["scenario"], dict(spec["fixed"]) | spec["runs"][2])
    monkeypatch.setenv(CRASH_ENV, victim)
    counts = run_sweep(spec_path, tmp_path / "out", workers=2)
    assert (tmp_path / "out" / ".crashed-once").exists()  # its worker did die
    assert counts["rows"] == 4 and counts["ok"] == 4
    monkeypatch.delenv(CRASH_ENV)
    serial = run_sweep(spec_path, tmp_path / "serial", workers=0)
    assert serial["rows"] == 4
    a, b = _rows(tmp_path / "out"), _rows(tmp_path / "serial")
    assert a[victim]["min_safety_margin_m"] == b[victim]["min_safety_margin_m"]


def test_a_sweep_over_several_scenarios_runs_every_point_on_each(tmp_path):
    """scenario = [a, b]: every grid point on each scenario, one row each with its
    scenario's name, and each row's metrics those of that scenario simulated directly;
    a name given twice, or one that does not load, is refused naming it."""
    import safehull

    path = tmp_path / "two.toml"
    path.write_text('scenario = ["paper-ecbf", "paper-nominal"]\n'
                    'set = { "time.horizon_s" = 3.0 }\n'
                    'metrics = ["min_safety_margin_m", "qp_infeasible_steps"]\n'
                    '[grid]\n"safety.alpha" = [4.0, 6.0]\n')  # fmt: skip
    spec = load_spec(path)
    assert spec["scenarios"] == ["paper-ecbf", "paper-nominal"]
    assert spec["run_scenarios"] == ["paper-ecbf"] * 2 + ["paper-nominal"] * 2
    counts = run_sweep(path, tmp_path / "out", workers=0)
    assert counts["rows"] == 4
    rows = list(_rows(tmp_path / "out").values())
    for row in rows:
        direct = safehull.simulate(
            safehull.load_scenario(
                row["scenario"], {"time.horizon_s": 3.0, "safety.alpha": row["set:safety.alpha"]}
            )
        )
        assert row["min_safety_margin_m"] == direct.metrics["min_safety_margin_m"]
    assert sorted((r["scenario"], r["set:safety.alpha"]) for r in rows) == [
        ("paper-ecbf", 4.0),
        ("paper-ecbf", 6.0),
        ("paper-nominal", 4.0),
        ("paper-nominal", 6.0),
    ]
    twice = tmp_path / "twice.toml"
    twice.write_text('scenario = ["paper-ecbf", "paper-ecbf"]\n[grid]\nseed = [0, 1]\n')
    with pytest.raises(ScenarioError, match="scenario"):
        load_spec(twice)
    typo = tmp_path / "typo2.toml"
    typo.write_text('scenario = ["paper-ecbf", "paper-ecbg"]\n[grid]\nseed = [0, 1]\n')
    with pytest.raises(ScenarioError) as err:
        run_sweep(typo, tmp_path / "typo", workers=0)
    assert [k for k, _ in err.value.problems][0].startswith("scenario (paper-ecbg)")


def test_a_base_scenario_that_does_not_load_is_refused_before_any_run(tmp_path):
    spec = tmp_path / "typo.toml"
    spec.write_text('scenario = "paper-ecbg"\n[grid]\n"safety.alpha" = [4.0, 5.0]\n')
    with pytest.raises(ScenarioError) as err:
        run_sweep(spec, tmp_path / "out", workers=0)
    assert err.value.problems[0][0].startswith("scenario (paper-ecbg)")
    runs = tmp_path / "out" / "runs"
    assert not runs.exists() or not list(runs.iterdir())


@pytest.mark.parametrize("path", sorted((Path(__file__).parents[2] / "sweeps").glob("*.toml")),
                         ids=lambda p: p.name)  # fmt: skip
def test_every_shipped_sweep_loads_each_of_its_runs(path, paper_runs):
    """The README's sweeps: each run's scenario with its overrides loads (a typo in a key
    or a value would make every row of the sweep invalid), and every metric it asks for is
    one a run reports."""
    import safehull
    from safehull.sweep import load_spec

    spec = load_spec(path)
    assert spec["runs"]
    for scenario, run in zip(spec["run_scenarios"], spec["runs"], strict=True):
        safehull.load_scenario(scenario, dict(spec["fixed"]) | run)
    assert set(spec["metrics"] or []) <= set(paper_runs["paper-ecbf"].metrics)


def test_the_alpha_example_varies_what_the_paper_case_is_built_around():
    """The README's first sweep: through the squeeze (41-60 s, where safety and containment
    conflict) and with D_s drawn around the case's own 2 m (it drew 0.4-0.6 m over 40 s:
    every run kept ~1.5 m and both figures were flat)."""
    import safehull

    spec = load_spec(Path(__file__).parents[2] / "sweeps" / "paper-ecbf-alpha.toml")
    assert spec["fixed"]["time.horizon_s"] >= 60.0
    drawn = [run["safety.safe_distance_m"] for run in spec["runs"]]
    built = safehull.load_scenario("paper-ecbf").safe_distance
    assert min(drawn) < built < max(drawn)
    assert len({run["safety.alpha"] for run in spec["runs"]}) >= 3


def test_values_are_grouped_as_they_are_or_in_ten_bins():
    from safehull.views.sweep_figures import grouped_by_value

    few = grouped_by_value([(1.0, 3), (2.0, 4), (1.0, 5)])
    assert few == {1.0: [3, 5], 2.0: [4]}
    many = grouped_by_value([(float(v), v) for v in range(100)])
    assert len(many) == 10 and sum(len(ys) for ys in many.values()) == 100
    centres = sorted(many)
    assert np.allclose(np.diff(centres), 9.9) and many[centres[0]] == list(range(10))
