"""A run that lost a margin is "unsafe", never "ok": the summary names what was lost first
and when, and the command fails (exit 4) unless the scenario or --allow-unsafe accepts it."""

from __future__ import annotations

import json

import pytest

import safehull
from safehull.cli.main import main
from safehull.metrics.safety import apply_safety_status, describe_loss, safety_losses

SAFE = {"status": "ok", "min_safety_margin_m": 0.4, "collision_steps": 0}


def _metrics(**kw):
    return SAFE | kw


def test_no_loss_keeps_the_status():
    m = dict(SAFE)
    apply_safety_status(m, allowed=False)
    assert m["status"] == "ok" and m["safety_lost"] == [] and m["unsafe_allowed"] is False


def test_each_kind_below_zero_is_a_loss_earliest_first():
    m = _metrics(
        min_safety_margin_m=-0.2, min_safety_margin_pair=[2, 3], min_safety_margin_time_s=9.0,
        first_collision_time_s=7.5, collision_steps=12,
        min_wall_margin_m=0.3, min_wall_margin_follower=1, min_wall_margin_wall=1,
        min_wall_margin_time_s=1.0,
        min_obstacle_margin_m=-0.05, min_obstacle_margin_follower=4,
        min_obstacle_margin_obstacle=2, min_obstacle_margin_time_s=3.0,
    )  # fmt: skip
    losses = safety_losses(m)
    assert [loss["kind"] for loss in losses] == ["obstacle", "pair"]  # by time: 3.0, 7.5
    assert losses[0] == {"kind": "obstacle", "min_margin_m": -0.05, "at_s": 3.0, "who": [4, 2]}
    assert losses[1]["who"] == [2, 3] and losses[1]["at_s"] == 7.5
    assert losses[1]["collision_steps"] == 12
    apply_safety_status(m, allowed=True)
    assert m["status"] == "unsafe" and m["unsafe_allowed"] is True
    assert describe_loss(losses[0]) == (
        "obstacle margin lost: first at t = 3.00 s; deepest follower 4 and obstacle 2 (min -0.05 m)"
    )
    assert "first at t = 7.50 s; deepest pair 2-3" in describe_loss(losses[1])
    # a first breach recorded (a simulation's) is when the loss began
    m["first_obstacle_breach_time_s"] = 1.5
    assert safety_losses(m)[0]["at_s"] == 1.5


def test_a_margin_of_exactly_zero_is_kept_and_a_diverged_run_stays_diverged():
    m = _metrics(min_safety_margin_m=0.0)
    apply_safety_status(m, allowed=False)
    assert m["status"] == "ok"
    m = _metrics(status="diverged", min_safety_margin_m=-1.0, min_safety_margin_pair=[1, 2])
    apply_safety_status(m, allowed=False)
    assert m["status"] == "diverged" and m["safety_lost"][0]["kind"] == "pair"


def test_case1_is_unsafe_and_says_which_pair_and_when(paper_runs):
    nominal = paper_runs["paper-nominal"].metrics
    assert nominal["status"] == "unsafe" and nominal["unsafe_allowed"] is True
    (loss,) = nominal["safety_lost"]
    assert loss["kind"] == "pair" and loss["who"] == nominal["min_safety_margin_pair"]
    assert loss["at_s"] == nominal["first_collision_time_s"] > 0.0
    assert loss["min_margin_m"] == nominal["min_safety_margin_m"] < 0.0
    for name in ("paper-ecbf", "paper-ecbf-smooth"):
        m = paper_runs[name].metrics
        assert m["status"] == "ok" and m["safety_lost"] == [], name


def test_the_losses_match_the_margins_of_a_run_without_the_filter():
    """obstacle-field with the filter off: every kind whose smallest margin is negative is
    listed, and no other."""
    sc = safehull.load_scenario("obstacle-field", {"safety.enabled": False,
                                                    "time.horizon_s": 30.0})  # fmt: skip
    m = safehull.simulate(sc).metrics
    negative = {kind for kind, key in (("pair", "min_safety_margin_m"),
                                       ("wall", "min_wall_margin_m"),
                                       ("obstacle", "min_obstacle_margin_m"))
                if m.get(key) is not None and m[key] < 0}  # fmt: skip
    assert negative, "the check needs a run that loses a margin"
    assert {loss["kind"] for loss in m["safety_lost"]} == negative
    assert m["status"] == "unsafe"
    for loss in m["safety_lost"]:
        if loss["kind"] != "pair":  # began at the first breach, no later than the deepest
            kind = loss["kind"]
            assert loss["at_s"] == m[f"first_{kind}_breach_time_s"]
            assert loss["at_s"] <= m[f"min_{kind}_margin_time_s"]
    kept = safehull.simulate(safehull.load_scenario("obstacle-field",
                                                    {"time.horizon_s": 30.0})).metrics  # fmt: skip
    assert kept["status"] == "ok" and kept["first_obstacle_breach_time_s"] is None


@pytest.mark.parametrize(
    "extra, code",
    [((), 0), (("--set", "safety.allow_unsafe=false"), 4),
     (("--set", "safety.allow_unsafe=false", "--allow-unsafe"), 0)],
)  # fmt: skip
def test_the_exit_status_of_an_unsafe_run(tmp_path, capsys, extra, code):
    out = tmp_path / "run"
    assert main(["run", "paper-nominal", "--out", str(out), "--no-figures", *extra]) == code
    err = capsys.readouterr().err
    assert ("error: pair margin lost: first at t =" in err) == (code == 4)
    assert ("warning: pair margin lost: first at t =" in err) == (code == 0)
    assert "deepest pair 2-3" in err
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["status"] == "unsafe"  # the files are kept and say so, waived or not
