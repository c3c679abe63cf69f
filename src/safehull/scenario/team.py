"""The scenario's team section: the followers' start, per-follower constants and the
graph's edges."""

from __future__ import annotations

import math
from pathlib import Path
from typing import NamedTuple

import numpy as np

from safehull.config.schema import (
    ScenarioConfig,
)
from safehull.graph.containment import GraphError
from safehull.graph.generators import generated_edges


def per_follower(value, n: int, key: str, problems, width: int | None = None) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if width is None:
        if arr.ndim == 0:
            return np.full(n, float(arr))
        if arr.shape != (n,):
            problems.append((key, f"needs one value or {n} (one per follower), got {arr.size}"))
            return np.full(n, float(arr.flat[0]) if arr.size else 1.0)
        return arr
    if arr.ndim == 1:
        return np.tile(arr, (n, 1))
    if arr.shape != (n, width):
        problems.append((key, f"needs one entry or {n} (one per follower), got {arr.shape[0]}"))
        return np.tile(arr[0], (n, 1))
    return arr


class TeamStart(NamedTuple):
    positions: np.ndarray  # (N, 3)
    velocities: np.ndarray  # (N, 3)
    positions_ok: bool  # both had the right shape (the safe-start check needs them)
    drag: np.ndarray  # (N, 3)
    alpha: np.ndarray  # (N,)
    omega: np.ndarray  # (N, 3) ESO bandwidths


def team_start(cfg: ScenarioConfig, problems) -> TeamStart:
    """The followers' initial state and per-follower constants."""
    n = cfg.team.n_followers
    formation = cfg.team.formation
    given = (cfg.team.initial_position is None) != (formation is None)
    if not given:
        problems.append(("team.initial_position", "give initial_position or formation (one)"))
        positions = np.zeros((0, 3))
    elif formation is not None:
        positions = lattice_positions(n, formation.spacing_m, formation.center,
                                      formation.columns, formation.layers)  # fmt: skip
    else:
        positions = np.asarray(cfg.team.initial_position, float)
    positions_ok = positions.shape == (n, 3)
    if not positions_ok and given:  # an empty list too: the engine would get no state
        problems.append(
            (
                "team.initial_position",
                f"needs {n} positions (team.n_followers), got {len(positions)}",
            )
        )
        positions = np.zeros((n, 3))
    velocities = np.zeros((n, 3))
    if cfg.team.initial_velocity is not None:
        velocities = np.asarray(cfg.team.initial_velocity, float)
        if velocities.shape != (n, 3):
            problems.append(
                ("team.initial_velocity", f"needs {n} velocities, got {len(velocities)}")
            )
            velocities = np.zeros((n, 3))
            positions_ok = False
    drag = per_follower(cfg.team.drag, n, "team.drag", problems, width=3)
    alpha = per_follower(cfg.safety.alpha, n, "safety.alpha", problems)
    omega = np.broadcast_to(np.asarray(cfg.observers.eso_bandwidth, float), (n, 3)).copy()
    return TeamStart(positions, velocities, positions_ok, drag, alpha, omega)


def lattice_positions(n, spacing, center, columns=None, layers=1) -> np.ndarray:
    """(N, 3) start positions on a lattice (config.FormationConfig), m."""
    per_layer = math.ceil(n / layers)
    columns = columns or math.ceil(math.sqrt(per_layer))
    rows = math.ceil(per_layer / columns)
    k = np.arange(n)
    layer, rest = np.divmod(k, per_layer)
    row, column = np.divmod(rest, columns)
    grid = np.column_stack([column - (columns - 1) / 2, row - (rows - 1) / 2,
                            layer - (layers - 1) / 2]).astype(float)  # fmt: skip
    return np.asarray(center, float) + spacing * grid


def graph_edges(cfg: ScenarioConfig, team: TeamStart, source: str, problems) -> list | None:
    """The graph's edges: as listed, plus the generator's (graph.generated_edges)."""
    edges = list(cfg.graph.edges)
    gen = cfg.graph.generator
    if gen is None:
        if not edges:
            problems.append(("graph.edges", "no edges (list them, or give graph.generator)"))
        return edges
    if not team.positions_ok:
        return None
    if gen.kind == "random_geometric" and gen.radius_m is None:
        problems.append(("graph.generator.radius_m", "random_geometric needs it"))
        return None
    if gen.kind == "file" and gen.path is None:
        problems.append(("graph.generator.path", "kind = 'file' needs the edge file"))
        return None
    path = None
    if gen.path is not None:
        path = Path(gen.path)
        if not path.is_absolute() and Path(source).parent.is_dir():
            beside = Path(source).parent / path
            path = beside if beside.exists() else path
    leaders = np.asarray(cfg.leaders.center, float) + np.asarray(cfg.leaders.shape, float)
    try:
        edges += generated_edges(gen.kind, team.positions, leaders, k=gen.k,
                                 radius=gen.radius_m, leader_links=gen.leader_links,
                                 weight=gen.weight, path=path,
                                 leader_weights=gen.leader_weights)  # fmt: skip
    except GraphError as exc:
        problems.append(("graph.generator", str(exc)))
        return None
    return edges
