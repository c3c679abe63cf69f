"""No library warning reaches the user's terminal: every command that computes or draws,
on an ordinary run, a run with walls and obstacles and a diverging one, records no Python
warning (numpy's floating-point ones included) and prints none."""

from __future__ import annotations

import contextlib
import io
import re
import warnings

import pytest

from safehull.cli.main import main


def _quiet_run(argv):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            code = main(argv)
    return code, caught, err.getvalue()


def test_no_command_lets_a_library_warning_through(tmp_path):
    pytest.importorskip("foxglove")
    spec = tmp_path / "s.toml"
    spec.write_text('scenario = "paper-ecbf"\nset = { "time.horizon_s" = 2.0 }\n'
                    '[grid]\n"safety.alpha" = [3.0, 5.0]\n')  # fmt: skip
    a, b, c, d = (str(tmp_path / k) for k in "abcd")
    diverging = ["--set", "nominal.k3=1e5", "--set", "nominal.k4=1e5"]
    commands = [
        (["list"], 0), (["schema"], 0), (["validate", "obstacle-field"], 0),
        (["run", "paper-ecbf", "--set", "time.horizon_s=3", "--out", a], 0),
        (["run", "obstacle-field", "--set", "time.horizon_s=3", "--out", c], 0),
        (["run", "paper-nominal", *diverging, "--set", "time.horizon_s=10", "--out", d], 3),
        (["run", "paper-nominal", "--set", "time.horizon_s=3", "--no-figures", "--out", b], 0),
        (["compare", b, a, "--out", str(tmp_path / "cmp")], 0),
        (["report", b, a], 0), (["report", d], 0),
        (["animate", c, "--out", str(tmp_path / "c.gif"), "--fps", "4", "--quiet"], 0),
        (["animate", d, "--out", str(tmp_path / "d.gif"), "--fps", "4", "--quiet"], 0),
        (["export", c, "--mcap"], 0), (["export", d, "--mcap"], 0),
        (["sweep", str(spec), "--workers", "0", "--out", str(tmp_path / "sw"), "--quiet"], 0),
    ]  # fmt: skip
    for argv, expected in commands:
        code, caught, err = _quiet_run(argv)
        assert code == expected, (argv, err)
        shown = [f"{w.category.__name__}: {w.message} ({w.filename}:{w.lineno})" for w in caught]
        assert shown == [], argv
        assert not re.search(r"\w+Warning\b", err), (argv, err)
