"""The command line end to end on a short scenario, and result files round-tripping."""

import json

import h5py
import numpy as np
import pytest

import safehull
from safehull.cli.main import main

SHORT = ["--set", "time.horizon_s=6.0"]
FIGURES = ["trajectories", "trajectories_views", "safety_margin", "tracking_error", "control_input"]


def test_run_writes_everything_and_round_trips(tmp_path, capsys):
    out = tmp_path / "ecbf"
    assert main(["run", "paper-ecbf", "--out", str(out), *SHORT]) == 0
    text = capsys.readouterr().out
    assert "min safety margin" in text and "engine time" in text
    for stem in FIGURES:
        assert (out / f"{stem}.png").stat().st_size > 10_000
        assert (out / f"{stem}.pdf").stat().st_size > 1_000
    assert not list(out.glob(".*tmp"))  # atomic writes leave no temporaries
    metrics = json.loads((out / "metrics.json").read_text())
    for key in (
        "min_safety_margin_m",
        "collision_steps",
        "first_collision_time_s",
        "max_input_violation",
        "containment_error_final_m",
        "containment_error_rms_tail_m",
        "hull_distance_max_m",
        "fto_settle_time_s",
        "fto_bound_s",
        "eso_error_rms",
        "qp_modified_fraction",
        "qp_infeasible_steps",
        "wall_time_s",
        "compile_time_s",
        "steps",
        "realtime_factor",
    ):
        assert key in metrics, key
    assert metrics["steps"] == 6000

    loaded = safehull.load_result(out)
    direct = safehull.simulate(safehull.load_scenario("paper-ecbf", {"time.horizon_s": 6.0}))
    assert loaded.scenario_name == "paper-ecbf"
    assert set(loaded.arrays) == set(direct.arrays)
    for name, arr in direct.arrays.items():
        np.testing.assert_array_equal(loaded[name], arr, err_msg=name)
    with h5py.File(out / "result.h5") as f:
        assert f["x"].attrs["units"] == "m"
        assert f["u"].attrs["units"] == "m/s^2"
        # The resolved scenario (overrides applied), not the file as shipped.
        assert "horizon_s = 6.0" in f.attrs["scenario_toml"]


def test_run_json_and_quiet(tmp_path, capsys):
    assert (
        main(
            ["run", "paper-nominal", "--out", str(tmp_path / "a"), "--json", "--no-figures", *SHORT]
        )
        == 0
    )
    payload = json.loads(capsys.readouterr().out)
    assert payload["metrics"]["scenario"] == "paper-nominal"
    assert not (tmp_path / "a" / "trajectories.png").exists()
    assert (
        main(
            [
                "run",
                "paper-nominal",
                "--out",
                str(tmp_path / "b"),
                "--quiet",
                "--no-figures",
                *SHORT,
            ]
        )
        == 0
    )
    assert capsys.readouterr().out == ""


def test_compare(tmp_path, capsys):
    a, b = tmp_path / "nominal", tmp_path / "ecbf"
    assert main(["run", "paper-nominal", "--out", str(a), "--quiet", "--no-figures", *SHORT]) == 0
    assert main(["run", "paper-ecbf", "--out", str(b), "--quiet", "--no-figures", *SHORT]) == 0
    capsys.readouterr()
    assert main(["compare", str(a), str(b), "--out", str(tmp_path / "cmp"), "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert set(payload) == {"out", "paper-nominal", "paper-ecbf"}
    for stem in (
        "compare_safety_margin",
        "compare_tracking_error",
        "compare_control_input",
        "compare_trajectories",
    ):
        assert (tmp_path / "cmp" / f"{stem}.png").exists()
    assert main(["compare", str(a), str(tmp_path / "missing")]) == 2


def test_list_validate_schema(capsys):
    assert main(["list", "--json"]) == 0
    names = json.loads(capsys.readouterr().out)
    assert {"paper-nominal", "paper-ecbf", "paper-ecbf-smooth"} <= set(names)
    assert main(["validate", "paper-ecbf", "--json"]) == 0
    facts = json.loads(capsys.readouterr().out)
    assert facts["valid"] and abs(facts["fto_bound_s"] - 15.45) < 0.01
    assert main(["schema"]) == 0
    assert "properties" in json.loads(capsys.readouterr().out)


def test_bad_override_is_an_input_error(capsys):
    assert main(["run", "paper-ecbf", "--set", "nonsense"]) == 2
    assert "KEY=VALUE" in capsys.readouterr().err


def test_a_large_teams_summary_gives_extremes_not_every_follower():
    """swarm-1000's summary printed two lines of ~9 900 characters (a number per
    follower): a list longer than eight is its smallest and largest, with who."""
    from safehull.cli.common import fmt, numbered

    values = [0.5] * 1000
    values[16], values[2], values[40] = 2.0, 0.01, float("nan")
    text = fmt(values, "m")
    assert text == "min 0.01 (follower 3), max 2 (follower 17) of 1000 m"
    assert fmt([0.1, 0.2], "m") == "0.1, 0.2 m"  # a small team: every follower
    assert numbered(list(range(1, 33))).endswith(", ... (32 in all)")
    assert numbered([1, 2]) == "1, 2"


def test_a_first_flight_says_what_it_compiles(tmp_path, monkeypatch, capsys):
    """A flight names each piece of compiled code it does not find in the cache (a first
    `fly --demo` was silent for 90 s before its first event); found ones, or --quiet: none."""
    from safehull.cli.common import compile_notice

    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    compile_notice(["law", "vehicle", "simulator"])
    err = capsys.readouterr().err
    assert "the follower law" in err and "vehicle's model" in err and "simulator" in err
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "follower.compiled_follower_law-12.py311.nbi").write_bytes(b"")
    compile_notice(["law", "vehicle"])
    err = capsys.readouterr().err
    assert "follower law" not in err and "vehicle's model" in err
    compile_notice(["vehicle"], quiet=True)
    compile_notice(["law"])
    assert capsys.readouterr().err == ""


def test_every_option_of_every_command_says_what_it_does():
    import argparse

    from safehull.cli.main import build_parser

    parser = build_parser()
    commands = parser.get_default("commands")
    assert len(commands) >= 14
    missing = [
        (name, action.option_strings or [action.dest])
        for name, command in commands.items()
        for action in command._actions
        if not action.help and not isinstance(action, argparse._HelpAction)
    ]
    assert missing == []


def test_an_unknown_option_gets_the_commands_usage_and_the_nearest_option(capsys):
    assert main(["run", "paper-ecbf", "--no-figuers"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("usage: safehull run ") and "did you mean --no-figures?" in err
    assert main(["fly", "experiment", "--dmeo"]) == 2
    err = capsys.readouterr().err
    assert "usage: safehull fly " in err and "did you mean --demo?" in err
    assert main(["report", "a", "--zzzzzz"]) == 2
    err = capsys.readouterr().err
    assert "usage: safehull report " in err and "did you mean" not in err


BAD_THREADS = [("0", "at least one thread"), ("two", "whole number"), ("1.5", "whole number"),
               ("-3", "at least one")]  # fmt: skip


@pytest.mark.parametrize("value, said", BAD_THREADS)
def test_a_bad_thread_count_is_an_input_error_before_anything_runs(value, said, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "paper-ecbf", "--threads", value, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"--threads {value!r}" in err and said in err
    assert not out.exists()
