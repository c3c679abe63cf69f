"""``safehull compare-methods``: every safety.method on the same scenarios as a sweep, the
table, the figure and the page made from the sweep's Parquet rows alone."""

from __future__ import annotations

import pyarrow.parquet as pq

from safehull.cli.main import main
from safehull.views.methods_page import methods_markdown, safety_cell


def test_the_methods_table_is_the_parquet_rows_and_the_spec_runs_again(tmp_path, capsys):
    out = tmp_path / "cmp"
    methods = ["ecbf", "apf", "centralized"]
    code = main(["compare-methods", "swap-6", "--methods", *methods, "--set",
                 "time.horizon_s=20", "--workers", "0", "--quiet", "--out", str(out)])  # fmt: skip
    assert code == 0
    rows = pq.read_table(out / "metrics.parquet").to_pylist()
    by_method = {r["set:safety.method"]: r for r in rows}
    assert sorted(by_method) == sorted(methods) and len(rows) == 3
    # the head-on swap: the potential fields lose the pair, the two QPs keep it
    assert by_method["apf"]["status"] == "unsafe" and by_method["apf"]["min_safety_margin_m"] < 0
    for m in ("ecbf", "centralized"):
        assert by_method[m]["status"] == "ok" and by_method[m]["collision_steps"] == 0
        assert by_method[m]["time_per_follower_period_us"] > 0
    table = (out / "methods.md").read_text(encoding="utf-8")
    assert table == methods_markdown(rows, (["swap-6"], methods))  # made from the rows alone
    line = next(t for t in table.splitlines() if t.startswith("| `swap-6`"))
    assert line.removesuffix(" |").split(" | ")[1:4] == [safety_cell(by_method[m]) for m in methods]
    assert safety_cell(by_method["apf"]).startswith("**-")  # a lost margin stands out
    tail = by_method["ecbf"]["containment_error_rms_tail_max_m"]
    assert tail >= 0.0 and f"| `swap-6` | {tail:.3g} / " in table  # the containment table
    page = (out / "methods.html").read_text(encoding="utf-8")
    assert "Which filter, when" in page and "data:image/png;base64," in page
    assert (out / "methods_margin.png").stat().st_size > 5_000
    # the spec it wrote is a sweep spec: run again, every run is found done
    capsys.readouterr()
    assert main(["sweep", str(out / "compare-methods.toml"), "--workers", "0", "--out",
                 str(out), "--json"]) == 0  # fmt: skip
    assert '"already_done": 3' in capsys.readouterr().out


def test_an_unknown_method_is_refused_with_exit_2(tmp_path, capsys):
    assert main(["compare-methods", "swap-6", "--methods", "ecbf", "mpc", "--out",
                 str(tmp_path / "x")]) == 2  # fmt: skip
    assert "unknown mpc" in capsys.readouterr().err
