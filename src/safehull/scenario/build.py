"""Building a Scenario: parse and validate the file, check what only the whole scenario can
tell (section by section, in order), derive the design (:func:`build_scenario`)."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from safehull._textio import shorten
from safehull.config.errors import ScenarioError, pydantic_problems, range_problems
from safehull.config.load import (
    looks_like_path,
    read_source,
    resolve_bases,
    resolved_toml,
    set_override,
)
from safehull.config.schema import ScenarioConfig
from safehull.control.eso import eso_error_bound, eso_settling_time
from safehull.graph.containment import (
    GraphError,
    containment_graph,
)
from safehull.scenario.checks import (
    time_grid,
    vehicle_model,
)
from safehull.scenario.disturbance import build_disturbance
from safehull.scenario.model import Scenario
from safehull.scenario.observers import (
    build_leaders,
    check_nominal,
    check_observers,
    checked_fto_bound,
)
from safehull.scenario.safety import build_links, build_safety, check_sensing
from safehull.scenario.team import graph_edges, team_start


def build_scenario(
    config: ScenarioConfig,
    text: str = "",
    source: str = "scenario",
    allow_unsafe_start: bool = False,
) -> Scenario:
    """Check a parsed config as a whole and derive everything the engine needs.

    With ``allow_unsafe_start`` a start outside Lemma 2.5's invariant set is accepted and
    recorded in ``Scenario.unsafe_start`` (the run is then outside the guarantee).

    Raises
    ------
    ScenarioError
        Listing every problem found, one ``(key, reason)`` each.
    """
    problems: list[tuple[str, str]] = []
    cfg = config
    n = cfg.team.n_followers
    m = len(cfg.leaders.shape)
    if m < 1:
        problems.append(("leaders.shape", "at least one leader offset is needed"))

    # Time grid and budgets first: every later check may cost up to O(steps) or O(N log N).
    grid = time_grid(cfg.time, n, problems, all_pairs=cfg.safety.sensing_radius_m is None)
    if grid is None:
        raise ScenarioError(problems, source)
    steps, control_dt, control_every, log_every = grid

    team = team_start(cfg, problems)
    graph = None
    edges = graph_edges(cfg, team, source, problems)
    try:  # Sec. 2.5
        if edges is not None and (edges or cfg.graph.generator is not None):
            graph = containment_graph(n, m, edges, cfg.graph.mirror_follower_edges)
    except GraphError as exc:
        problems.append(("graph.edges", str(exc)))
    maneuver, r_max = build_leaders(cfg, problems)
    fto_initial = check_observers(cfg, team.omega, control_dt, graph, maneuver, problems)
    check_nominal(cfg, problems)
    disturbance, fan, delta_bar, delta_rate_bar = build_disturbance(cfg, problems)
    used_bound = delta_bar if cfg.safety.disturbance_bound is None else cfg.safety.disturbance_bound
    metric, gains, barriers, unsafe_start = build_safety(cfg, team, float(used_bound),
                                                         allow_unsafe_start, problems)  # fmt: skip
    vehicle, attitude_every = vehicle_model(cfg, control_dt, problems)
    fto_bound = checked_fto_bound(cfg, graph, problems)
    check_sensing(cfg, team, metric, used_bound, control_dt, problems)
    links = build_links(cfg, control_dt, problems)

    if problems:
        raise ScenarioError(problems, source)
    assert graph is not None and maneuver is not None
    omega_min = float(team.omega.min())
    return Scenario(
        config=cfg,
        text=text,
        graph=graph,
        maneuver=maneuver,
        disturbance=disturbance,
        fan=fan,
        drag=team.drag,
        alpha=team.alpha,
        eso_bandwidth=team.omega,
        initial_position=team.positions,
        initial_velocity=team.velocities,
        fto_initial=fto_initial,
        ecbf_gains=gains,
        metric=metric,
        disturbance_bound=float(used_bound),
        disturbance_model_bound=float(delta_bar),
        disturbance_rate_bound=delta_rate_bar,
        eso_error_bound=eso_error_bound(delta_rate_bar, omega_min),
        eso_settle_time=eso_settling_time(omega_min),
        fto_bound=float(fto_bound),
        leader_accel_max=r_max,
        steps=int(steps),
        control_every=int(control_every),
        log_every=int(log_every),
        vehicle=vehicle,
        attitude_every=attitude_every,
        unsafe_start=tuple(reason for _, reason in unsafe_start),
        barriers=barriers,
        links=links,
    )


def parse_scenario(
    text: str,
    source: str = "scenario",
    overrides: dict[str, Any] | None = None,
    allow_unsafe_start: bool = False,
    directory: Path | None = None,
) -> Scenario:
    """Parse and validate TOML text (see :func:`load_scenario`).

    ``directory`` is where a relative ``base`` file is looked for.
    """
    try:
        data = resolve_bases(tomllib.loads(text), source, directory)
        for key, value in (overrides or {}).items():
            set_override(data, key, value)
        config = ScenarioConfig.model_validate(data)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError([("(file)", f"invalid TOML: {shorten(exc, 200)}")], source) from None
    except ValidationError as exc:
        raise ScenarioError(pydantic_problems(exc, ScenarioConfig), source) from None
    except RecursionError:
        raise ScenarioError([("(file)", "arrays or tables nested too deeply")], source) from None
    problems = range_problems(config.model_dump())
    if problems:
        raise ScenarioError(problems, source)
    return build_scenario(
        config, resolved_toml(config), source, allow_unsafe_start=allow_unsafe_start
    )


def load_scenario(
    path_or_name: str | Path,
    overrides: dict[str, Any] | None = None,
    allow_unsafe_start: bool = False,
) -> Scenario:
    """Load a scenario from a TOML file or by the name of a shipped one.

    Parameters
    ----------
    path_or_name : str or Path
        A path to a ``.toml`` file, or a shipped name such as ``"paper-ecbf"``. Anything
        that looks like a path must exist.
    overrides : dict, optional
        Dotted keys to replace before validation, e.g. ``{"time.horizon_s": 10.0}``.
    allow_unsafe_start : bool
        Accept a start outside Lemma 2.5's invariant set (reported, outside the guarantee).

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        One ``key: reason`` line per problem (at most ``MAX_PROBLEM_LINES``).
    """
    text, source = read_source(path_or_name)
    directory = Path(source).parent if looks_like_path(source) else None
    return parse_scenario(
        text, source, overrides, allow_unsafe_start=allow_unsafe_start, directory=directory
    )


def scenario_schema() -> dict:
    """JSON schema of the scenario file format."""
    return ScenarioConfig.model_json_schema()
