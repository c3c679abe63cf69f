"""The scenario's leaders, observers and nominal sections: the maneuver (5) and its bound,
the observers' conditions (Theorem 3.2, the ESO's sampling, the FTO's step), the nominal
gains (42) and the fixed-time bound (34)."""

from __future__ import annotations

import math

import numpy as np

from safehull.config.schema import (
    LeadersConfig,
    MoveConfig,
    RotateConfig,
    ScenarioConfig,
    VelocityRampConfig,
    WeaveConfig,
)
from safehull.graph.containment import (
    fixed_time_bound,
)
from safehull.leaders import (
    LeaderManeuver,
    Morph,
    Move,
    Rotate,
    VelocityRamp,
    Weave,
    as_primitives,
    maneuver_conflicts,
    max_leader_acceleration,
)
from safehull.scenario.checks import (
    check_fto_step,
)

#: Largest omega * control_dt accepted: the sampled ESO needs its bandwidth well below
#: the sample rate (about 30 samples per time constant).
MAX_ESO_OMEGA_DT = 0.2


def leader_maneuver(cfg: LeadersConfig) -> LeaderManeuver:
    prims = []
    for p in cfg.maneuver:
        if isinstance(p, MoveConfig):
            prims.append(Move(p.start, p.end, tuple(p.delta)))
        elif isinstance(p, VelocityRampConfig):
            prims.append(VelocityRamp(p.start, p.end, tuple(p.velocity)))
        elif isinstance(p, WeaveConfig):
            prims.append(
                Weave(p.start, p.end, tuple(p.amplitude), p.frequency, p.phase, p.rise, p.fall)
            )
        elif isinstance(p, RotateConfig):
            prims.append(Rotate(p.start, p.end, float(np.radians(p.angle_deg)), tuple(p.axis)))
        else:
            prims.append(Morph(p.start, p.end, tuple(tuple(o) for o in p.shape)))
    # Keep the file order for error messages: conflicts refer to maneuver[k] indices.
    return LeaderManeuver(tuple(cfg.center), tuple(tuple(o) for o in cfg.shape), tuple(prims))


def build_leaders(cfg: ScenarioConfig, problems) -> tuple[LeaderManeuver | None, float]:
    """The leaders' maneuver (5) and its largest acceleration, checked against r_bar;
    None when its primitives conflict (nothing that evaluates it can follow)."""
    n, m = cfg.team.n_followers, len(cfg.leaders.shape)
    maneuver = leader_maneuver(cfg.leaders)
    conflicts = maneuver_conflicts(maneuver)
    for text_problem in conflicts:
        key, _, reason = text_problem.partition(": ")
        problems.append((f"leaders.{key}", reason))
    if conflicts or m < 1:
        return None, 0.0
    maneuver = LeaderManeuver(maneuver.center, maneuver.shape, as_primitives(maneuver.primitives))
    r_max, r_t, r_j = max_leader_acceleration(maneuver, cfg.time.horizon_s)
    if r_max > cfg.leaders.r_bar:
        problems.append(
            (
                "leaders.r_bar",
                (
                    f"leader L{r_j + 1} ({n + r_j + 1}) accelerates "
                    f"at ||r||_inf = {r_max:.3f} m/s^2 "
                    f"(t = {r_t:.2f} s) > r_bar = {cfg.leaders.r_bar}; "
                    "slow the maneuver or raise "
                    "r_bar (and observers.fto_k2)"
                ),
            )
        )
    return maneuver, r_max


def check_observers(
    cfg: ScenarioConfig, omega, control_dt, graph, maneuver, problems
) -> np.ndarray:
    """The observers' conditions (Theorem 3.2, the ESO's sampling) and the FTO's initial
    estimates."""
    n = cfg.team.n_followers
    oc = cfg.observers
    if oc.fto_k2 <= cfg.leaders.r_bar:
        problems.append(
            (
                "observers.fto_k2",
                (f"= {oc.fto_k2} must exceed leaders.r_bar = {cfg.leaders.r_bar} (Theorem 3.2)"),
            )
        )
    omega_dt = float(omega.max()) * control_dt
    if omega_dt > MAX_ESO_OMEGA_DT:
        problems.append(
            (
                "observers.eso_bandwidth",
                (
                    f"omega * control_dt = {omega_dt:.3g} > "
                    f"{MAX_ESO_OMEGA_DT}: the control rate is "
                    "too slow for this ESO bandwidth; lower omega or time.control_dt_s"
                ),
            )
        )
    fto_initial = np.zeros((n, 3))
    if oc.fto_initial is not None:
        fto_initial = np.asarray(oc.fto_initial, float)
        if fto_initial.shape != (n, 3):
            problems.append(("observers.fto_initial", f"needs {n} velocities"))
            fto_initial = np.zeros((n, 3))
    if graph is not None and maneuver is not None:
        check_fto_step(cfg, graph, maneuver, fto_initial, control_dt, problems)
    return fto_initial


def check_nominal(cfg: ScenarioConfig, problems) -> None:
    """The nominal gains' conditions (42)."""
    nc = cfg.nominal
    if nc.k3 <= nc.nu1 / 2:
        problems.append(("nominal.k3", f"= {nc.k3} must exceed nu1/2 = {nc.nu1 / 2} (42)"))
    if nc.k4 <= nc.nu2 / 2:
        problems.append(("nominal.k4", f"= {nc.k4} must exceed nu2/2 = {nc.nu2 / 2} (42)"))


def checked_fto_bound(cfg: ScenarioConfig, graph, problems) -> float:
    """The fixed-time bound T2 (34) of this graph and these gains (inf without a graph)."""
    if graph is None:
        return np.inf
    oc = cfg.observers
    with np.errstate(all="ignore"):
        bound = fixed_time_bound(graph.t1, oc.fto_k1, oc.fto_k2, oc.fto_exponent, cfg.leaders.r_bar)
    if not math.isfinite(bound):
        problems.append(
            (
                "observers.fto_k1",
                "the fixed-time bound T2 (34) is not finite for these gains "
                "(fto_k1, fto_k2, fto_exponent) and this graph",
            )
        )
    return bound
