"""Hostile scenario files and --set values: exit 2, bounded output, no traceback, and
nothing written."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from importlib import resources

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from safehull.cli.main import main
from safehull.config.errors import MAX_PROBLEM_LINES, ScenarioError
from safehull.scenario.build import load_scenario

PAPER = tomllib.loads(resources.files("safehull.scenarios").joinpath("paper-ecbf.toml").read_text())


def _leaf_keys(data, prefix=""):
    for key, value in data.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, dict):
            yield from _leaf_keys(value, dotted + ".")
        elif not isinstance(value, list) or not value or not isinstance(value[0], dict):
            yield dotted


KEYS = sorted(_leaf_keys(PAPER))
HOSTILE_VALUES = st.one_of(
    st.sampled_from(
        [
            "nan",
            "inf",
            "-inf",
            "1e300",
            "-1e300",
            "5e-324",
            "1e-12",
            "0",
            "-1",
            "2e9",
            "9223372036854775808",
            "18446744073709551616",
            "true",
            '"x"',
            '""',
            "[]",
            "[[]]",
            "[1, 2]",
            "{a = 1}",
            '"' + "y" * 5000 + '"',
            "[" * 300 + "]" * 300,
        ]
    ),  # fmt: skip
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(min_value=-(2**70), max_value=2**70).map(str),
    st.text(max_size=40).map(json.dumps),
)


def _check_output(capsys, code):
    captured = capsys.readouterr()
    assert code in (0, 2), (code, captured.err[-2000:])
    assert "Traceback" not in captured.err + captured.out
    lines = captured.err.splitlines()
    assert len(lines) <= MAX_PROBLEM_LINES + 1
    assert all(len(line) <= 1200 for line in lines)
    return captured


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(key=st.sampled_from(KEYS), value=HOSTILE_VALUES)
def test_hostile_set_values_on_validate(capsys, key, value):
    code = main(["validate", "paper-ecbf", "--set", f"{key}={value}"])
    captured = _check_output(capsys, code)
    if code == 2:
        assert captured.err.startswith("error: ")


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(key=st.sampled_from(KEYS), value=HOSTILE_VALUES)
def test_hostile_scenario_files_write_nothing(tmp_path_factory, capsys, key, value):
    """A hostile file given to ``run``: if refused, exit 2 and no output folder at all."""
    folder = tmp_path_factory.mktemp("fuzz")
    text = resources.files("safehull.scenarios").joinpath("paper-ecbf.toml").read_text()
    section, _, leaf = key.rpartition(".")
    lines = text.splitlines()
    header = f"[{section}]" if section else None
    replaced, current = False, None
    for n, line in enumerate(lines):
        if line.startswith("["):
            current = line.strip()
        if (current == header or (header is None and current is None)) and line.split("=")[
            0
        ].strip() == leaf:
            lines[n] = f"{leaf} = {value}"
            replaced = True
            break
    if not replaced:
        return
    path = folder / "hostile.toml"
    path.write_text("\n".join(lines) + "\n")
    out = folder / "out"
    # Valid files run 0.05 s without figures; every refused one must leave nothing.
    code = main(
        ["run", str(path), "--out", str(out), "--no-figures", "--quiet",
         "--set", "time.horizon_s=0.05", "--set", "time.log_dt_s=0.01"]
    )  # fmt: skip
    captured = _check_output(capsys, code if code != 3 else 0)
    if code == 2:
        assert not out.exists(), captured.err
        assert [p.name for p in folder.iterdir()] == ["hostile.toml"]


@pytest.mark.parametrize(
    "override, key, fragment",
    [
        ({"team.n_followers": 10_000}, "team.n_followers", "pairs"),
        ({"team.n_followers": 300}, "team.initial_position", "needs 300 positions"),
        ({"team.initial_position": []}, "team.initial_position", "needs 3 positions"),
        ({"time.horizon_s": 1e9}, "time.dt_s", "budget"),
        ({"time.dt_s": 1e-12}, "time.dt_s", "budget"),
        ({"time.dt_s": 5e-324}, "time.dt_s", "magnitudes"),
        ({"safety.downwash_scale": 1e300}, "safety.downwash_scale", "magnitudes"),
        ({"team.n_followers": 2**63}, "team.n_followers", "less than or equal"),
        ({"time.log_dt_s": 1e300}, "time.log_dt_s", "magnitudes"),
        ({"time.log_dt_s": 1000.0}, "time.log_dt_s", "longer than horizon_s"),
        (
            {
                "disturbance.fan": {
                    "position": [0, 0, 1],
                    "direction": [1, 0, 0],
                    "strength": 1.0,
                    "radius_m": 5e-324,
                }
            },
            "disturbance.fan.radius_m",
            "magnitudes",
        ),  # fmt: skip
        ({"name": "a\nb"}, "name", "pattern"),
    ],
)
def test_values_float64_cannot_carry_are_refused_by_name(override, key, fragment):
    with pytest.raises(ScenarioError) as info:
        load_scenario("paper-ecbf", override)
    keys = [k for k, _ in info.value.problems]
    assert key in keys, info.value.problems
    assert any(fragment in reason for k, reason in info.value.problems if k == key)


def test_wrong_follower_count_is_one_line_per_key_not_per_pair():
    with pytest.raises(ScenarioError) as info:
        load_scenario("paper-ecbf", {"team.n_followers": 300})
    assert len(info.value.problems) <= 3
    assert len(str(info.value).splitlines()) <= 3


def test_many_problems_are_cut_with_a_count():
    shape = [[float(k), 0.0, 0.0] for k in range(3)]
    bad = {"leaders.maneuver": [{"kind": "move", "start": 5.0, "end": 1.0, "delta": [0, 0, 0]}]
           * 80, "leaders.shape": shape}  # fmt: skip
    with pytest.raises(ScenarioError) as info:
        load_scenario("paper-ecbf", bad)
    lines = str(info.value).splitlines()
    assert len(info.value.problems) >= 80
    assert len(lines) == MAX_PROBLEM_LINES + 1
    assert lines[-1].endswith(f"and {len(info.value.problems) - MAX_PROBLEM_LINES} more problems")


def test_long_values_are_truncated_in_messages(capsys):
    code = main(["validate", "paper-ecbf", "--set", "name=" + json.dumps("z" * 5_000_000)])
    err = capsys.readouterr().err
    assert code == 2 and len(err) < 2000 and "more characters" in err


@pytest.mark.parametrize(
    "content, fragment",
    [
        (b'name = "\xff\xfe"\n', "not UTF-8"),
        (b"x = " + b"[" * 5000 + b"]" * 5000 + b"\n", "nested too deeply"),
        (b"name = 'unterminated\n", "invalid TOML"),
    ],
)
def test_unreadable_files_are_input_errors(tmp_path, capsys, content, fragment):
    path = tmp_path / "bad.toml"
    path.write_bytes(content)
    assert main(["validate", str(path)]) == 2
    err = capsys.readouterr().err
    assert fragment in err and "Traceback" not in err


def test_a_path_that_does_not_exist_never_runs_a_shipped_scenario(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["validate", "./paper-nominal.toml"]) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["validate", "paper-nominal.toml"]) == 2
    (tmp_path / "paper-nominal.toml").mkdir()
    assert main(["validate", "paper-nominal.toml"]) == 2
    assert "is a directory" in capsys.readouterr().err
    assert main(["validate", "paper-nominal"]) == 0  # a bare name is the shipped one


def test_bad_arguments_exit_2_and_version(capsys):
    assert main(["run"]) == 2
    assert main(["frobnicate"]) == 2
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.startswith("safehull ")


def test_broken_pipe_is_quiet():
    proc = subprocess.run(
        f"{sys.executable} -m safehull.cli.main validate paper-ecbf | head -1",
        shell=True,
        capture_output=True,
        text=True,
        executable="/bin/bash",
    )
    assert proc.stdout.strip() == "paper-ecbf: valid"
    assert "Traceback" not in proc.stderr and "internal error" not in proc.stderr


def test_a_diverging_run_with_figures_keeps_its_samples(tmp_path, capsys):
    """Gains that blow the run up in 0.07 s: the figures cannot be drawn (overflowing
    samples); the data up to the divergence are written anyway, a view skipped says so in
    one line, no library warning reaches the terminal, and the exit is the divergence's."""
    out = tmp_path / "run"
    code = main(["run", "paper-nominal", "--set", "nominal.k3=1e5", "--set", "nominal.k4=1e5",
                 "--set", "time.horizon_s=10", "--out", str(out)])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 3
    assert (out / "result.h5").exists() and (out / "metrics.json").exists()
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"] == "diverged" and metrics["steps"] > 0
    assert "not drawn" in err and "internal error" not in err
    assert "Warning" not in err and "Traceback" not in err
    # its report, asked for on its own, is drawn from the overflowing samples without a
    # library warning reaching the terminal
    import warnings

    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        assert main(["report", str(out), "--out", str(tmp_path / "page.html")]) == 0
    assert not [w for w in seen if issubclass(w.category, RuntimeWarning)], seen
    assert (tmp_path / "page.html").stat().st_size > 10_000


def test_a_union_key_is_one_line_and_an_unknown_key_names_its_nearest():
    """pydantic reports a union once per member, with its type tags in the location
    ('safety.alpha.constrained-float'): one line per key, no tag; a typo names the key it
    most likely meant, inside the maneuver's union too."""
    with pytest.raises(ScenarioError) as info:
        load_scenario("paper-ecbf", {"safety.alpha": -1})
    assert [k for k, _ in info.value.problems] == ["safety.alpha"]
    assert "greater than 0" in info.value.problems[0][1] and "list" in info.value.problems[0][1]
    for key, near in (("safety.alfa", "alpha"), ("tiem.horizon_s", "time"),
                      ("leaders.maneuver[0].strat", "start"),
                      ("safety.deadlock.resolv", "resolve")):  # fmt: skip
        with pytest.raises(ScenarioError) as info:
            load_scenario("paper-ecbf", {key: 1})
        assert f"did you mean '{near}'?" in str(info.value), info.value
    with pytest.raises(ScenarioError) as info:
        load_scenario("paper-ecbf", {"safety.zzzz": 1})
    assert "did you mean" not in str(info.value)


def test_small_numbers_a_script_writes_are_accepted():
    """cos(pi/2) r = 6e-17 is an ordinary value (it was refused as outside the magnitudes);
    a subnormal still is."""
    start = [[0.0, 0.0, -6.35e-17], [2.0, 0.0, 0.0], [0.0, 2.0, 1e-40]]
    scenario = load_scenario("paper-ecbf", {"team.initial_position": start})
    assert scenario.initial_position[0, 2] == -6.35e-17
    with pytest.raises(ScenarioError, match="magnitudes"):
        load_scenario("paper-ecbf", {"time.dt_s": 5e-324})
