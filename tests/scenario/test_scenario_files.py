"""Scenarios that say what ran: the resolved scenario in result.h5 re-runs bit for bit;
``base =`` inheritance; ``--set`` into list elements."""

from __future__ import annotations

import numpy as np
import pytest

import safehull
from safehull.cli.main import main
from safehull.config.errors import ScenarioError
from safehull.scenario.build import load_scenario, parse_scenario


def test_stored_scenario_reruns_bit_for_bit(tmp_path):
    overrides = {"time.horizon_s": 3.0, "safety.alpha": 3.0, "leaders.maneuver[0].end": 14.0}
    first = safehull.simulate(load_scenario("paper-ecbf", overrides))
    first.save(tmp_path / "run")
    stored = safehull.load_result(tmp_path / "run")
    again = safehull.simulate(parse_scenario(stored.scenario_text, "stored"))
    assert again.scenario_name == "paper-ecbf"
    for name in first.arrays:
        np.testing.assert_array_equal(again[name], first[name], err_msg=name)
    config = parse_scenario(stored.scenario_text).config
    assert config.time.horizon_s == 3.0 and config.safety.alpha == 3.0
    assert config.leaders.maneuver[0].end == 14.0


def test_base_gives_the_same_configuration_as_overrides(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text(
        'base = "paper-ecbf"\nname = "mine"\n[time]\nhorizon_s = 2.0\n[safety]\nalpha = 4.0\n'
    )
    mine = load_scenario(path).config.model_dump()
    direct = load_scenario(
        "paper-ecbf", {"time.horizon_s": 2.0, "safety.alpha": 4.0, "name": "mine"}
    ).config.model_dump()
    assert mine == direct


def test_base_chains_relative_paths_and_refuses_cycles(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "b.toml").write_text('base = "paper-nominal"\nname = "b"\n')
    (tmp_path / "a.toml").write_text('base = "sub/b.toml"\nname = "a"\n[time]\nhorizon_s = 1.0\n')
    a = load_scenario(tmp_path / "a.toml").config
    assert a.name == "a" and not a.safety.enabled and a.time.horizon_s == 1.0
    (tmp_path / "c.toml").write_text('base = "d.toml"\nname = "c"\n')
    (tmp_path / "d.toml").write_text('base = "c.toml"\nname = "d"\n')
    with pytest.raises(ScenarioError, match="levels"):
        load_scenario(tmp_path / "c.toml")


def test_shipped_variants_inherit_the_paper_case():
    """The paper variants only state what differs from paper-ecbf."""
    ecbf = load_scenario("paper-ecbf").config
    nominal = load_scenario("paper-nominal").config
    smooth = load_scenario("paper-ecbf-smooth").config
    assert nominal.leaders == ecbf.leaders and smooth.leaders == ecbf.leaders
    assert not nominal.safety.enabled and smooth.observers.fto_mode == "implicit"
    assert nominal.model_copy(update={"safety": ecbf.safety, "name": ecbf.name,
                                      "description": ecbf.description}) == ecbf  # fmt: skip


def test_set_reaches_list_elements(capsys):
    base_end = load_scenario("paper-ecbf").config.leaders.maneuver[2].end
    scenario = load_scenario("paper-ecbf", {"leaders.maneuver[2].end": base_end + 1.0})
    assert scenario.config.leaders.maneuver[2].end == base_end + 1.0
    scenario = load_scenario("paper-ecbf", {"team.initial_position[1][2]": 9.5})
    assert scenario.initial_position[1, 2] == 9.5
    with pytest.raises(ScenarioError, match="no element"):
        load_scenario("paper-ecbf", {"leaders.maneuver[99].end": 40.0})
    assert main(["validate", "paper-ecbf", "--set", "leaders.maneuver[99].end=40"]) == 2
    assert "no element [99]" in capsys.readouterr().err
    assert main(["validate", "paper-ecbf", "--set", "a..b=1"]) == 2


def test_template_gives_good_results_and_sgn_is_warned_about():
    """The template a newcomer copies: with its chattering-free FTO the team ends inside a
    few millimetres of its targets; with the paper's sgn the summary says why it does not."""
    good = safehull.simulate(load_scenario("team-template")).metrics
    assert good["collision_steps"] == 0 and good["max_input_violation"] == 0.0
    assert good["containment_error_final_max_m"] < 5e-3
    assert good["warnings"] == []
    sgn = safehull.simulate(load_scenario("team-template", {"observers.fto_mode": "sgn"})).metrics
    assert sgn["containment_error_final_max_m"] > 0.1
    assert len(sgn["warnings"]) == 1 and "erratum 9" in sgn["warnings"][0]
