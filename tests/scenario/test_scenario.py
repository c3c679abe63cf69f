"""Bad scenario files give one clear line per problem, naming the key."""

import subprocess
import sys
from importlib import resources

import pytest

import safehull
from safehull.cli.main import main
from safehull.config.errors import ScenarioError
from safehull.scenario.build import load_scenario, parse_scenario

PAPER = resources.files("safehull.scenarios").joinpath("paper-ecbf.toml").read_text()
POSITIONS = [[7.0, 0.1, 9.8], [4.5, 0.1, 9.8], [1.0, -0.1, 10.1]]


def problems(overrides=None, text=PAPER):
    with pytest.raises(ScenarioError) as info:
        parse_scenario(text, "paper-ecbf.toml", overrides)
    return info.value.problems


@pytest.mark.parametrize(
    "overrides, key, reason",
    [
        ({"safety.safe_distnace_m": 2.0}, "safety.safe_distnace_m", "unknown key"),
        ({"observers.fto_k1": "fast"}, "observers.fto_k1", "valid number"),
        ({"observers.fto_k1": "1.0"}, "observers.fto_k1", "valid number"),
        ({"safety.safe_distance_m": -2.0}, "safety.safe_distance_m", "greater than 0"),
        ({"safety.poles": [-1.0, 2.0]}, "safety.poles[1]", "less than 0"),
        ({"time.integrator": "rk45"}, "time.integrator", "'rk4' or 'euler'"),
        (
            {"leaders.maneuver": [{"kind": "spin", "start": 0.0, "end": 1.0}]},
            "leaders.maneuver[0]",
            "kind",
        ),
        ({"graph.edges": [[4, 1], [5, 2], [1, 2]]}, "graph.edges", "not reached"),
        (
            {"graph.edges": [[4, 1], [5, 2], [6, 3], [1, 2, 1.0], [2, 1, 3.0], [2, 3]]},
            "graph.edges",
            "directed follower edge",
        ),
        ({"observers.fto_k2": 3.5}, "observers.fto_k2", "must exceed leaders.r_bar"),
        ({"leaders.r_bar": 1.0, "observers.fto_k2": 4.0}, "leaders.r_bar", "accelerates"),
        (
            {"team.initial_position": [[7.0, 0.1, 9.8], [6.0, 0.1, 9.8], [1.0, -0.1, 10.1]]},
            "team.initial_position",
            "inside the unsafe set",
        ),
        ({"team.initial_position": POSITIONS[:2]}, "team.initial_position", "needs 3"),
        (
            {"time.dt_s": 0.02, "time.control_dt_s": 0.02, "time.log_dt_s": 0.02},
            "observers.eso_bandwidth",
            "too slow for this ESO bandwidth",
        ),
        (
            {"observers.fto_initial": [[60.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]},
            "time.control_dt_s",
            "would diverge",
        ),
        ({"time.control_dt_s": 0.0015}, "time.control_dt_s", "whole multiple"),
        ({"nominal.k3": 0.4}, "nominal.k3", "(42)"),
        ({"safety.input_form": "literal"}, "safety.alpha", "alpha >= g"),
        (
            {
                "leaders.maneuver": [
                    {"kind": "move", "start": 5.0, "end": 2.0, "delta": [0.0, 0.0, 1.0]}
                ]
            },
            "leaders.maneuver[0]",
            "after start",
        ),
    ],
)
def test_bad_input_names_the_key(overrides, key, reason):
    found = problems(overrides)
    assert any(k == key and reason in r for k, r in found), found


def test_nan_and_inf_are_rejected():
    for literal in ("nan", "inf", "-inf"):
        found = problems(text=PAPER.replace("fto_k1 = 1.0", f"fto_k1 = {literal}"))
        assert any(k == "observers.fto_k1" and "finite" in r for k, r in found), found


def test_invalid_toml_and_missing_file():
    found = problems(text=PAPER.replace("[time]", "[time"))
    assert found[0][0] == "(file)" and "invalid TOML" in found[0][1]
    with pytest.raises(ScenarioError, match="no file or shipped scenario"):
        load_scenario("no-such-scenario")


def test_unsafe_start_is_fine_without_the_filter():
    scenario = load_scenario(
        "paper-nominal",
        {"team.initial_position": [[7.0, 0.1, 9.8], [6.0, 0.1, 9.8], [1.0, -0.1, 10.1]]},
    )
    assert scenario.n_followers == 3


def test_every_problem_reported_at_once():
    found = problems({"observers.fto_k2": 3.0, "nominal.k4": 0.1})
    keys = {k for k, _ in found}
    assert {"observers.fto_k2", "nominal.k4"} <= keys


def test_shipped_scenarios_validate_with_design_values():
    for name in ("paper-nominal", "paper-ecbf", "paper-ecbf-smooth"):
        s = load_scenario(name)
        assert s.steps == 100_000 and s.control_every == 1
        assert s.fto_bound == pytest.approx(15.45, abs=0.01)
        assert s.disturbance_bound == pytest.approx(0.555, abs=1e-3)


def test_cli_bad_file_one_line_per_problem_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(
        PAPER.replace("fto_k2 = 4.0", "fto_k2 = [4.0]").replace(
            "[safety]", "[safety]\ncolour = 'red'"
        )
    )
    assert main(["validate", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2
    assert all(line.startswith(f"error: {bad}: ") for line in err)
    assert any("safety.colour: unknown key" in line for line in err)
    assert any("observers.fto_k2" in line for line in err)
    assert main(["run", str(bad), "--out", str(tmp_path / "never")]) == 2
    assert not (tmp_path / "never").exists()


def test_cli_entry_point_prints_no_traceback(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(PAPER.replace("k3 = 3.0", "k3 = 'three'"))
    proc = subprocess.run(
        [sys.executable, "-m", "safehull", "validate", str(bad)],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert (
        proc.stderr.strip() == f"error: {bad}: nominal.k3: Input should be a valid number "
        '(got "three")'
    )


def test_schema_lists_the_sections():
    schema = safehull.scenario.scenario_schema()
    assert {"time", "team", "graph", "leaders", "safety"} <= set(schema["properties"])


def test_list_is_in_name_order(capsys):
    assert main(["list"]) == 0
    names = [line.split()[0] for line in capsys.readouterr().out.splitlines()]
    assert names == sorted(names)
