"""The scenario's safety and comms sections: the filter's metric, gains and static
barriers, the safe start, the sensing radius, the link model's memory."""

from __future__ import annotations

import numpy as np

from safehull.config.schema import (
    ScenarioConfig,
)
from safehull.control.ecbf import (
    downwash_metric,
    hocbf_gains,
    pole_placement_gains,
)
from safehull.links import LinkSettings, history_window
from safehull.neighbours import radius_needed
from safehull.scenario.braking import braking_problems, unsafe_braking_starts
from safehull.scenario.checks import (
    static_barriers,
    unsafe_barrier_starts,
    unsafe_pair_starts,
)
from safehull.scenario.team import TeamStart


def barrier_gains(sc) -> np.ndarray:
    """K of (51) for the ECBF and HOCBF rows: by pole placement (the paper's), or from the
    HOCBF's class-K gains (control.ecbf.hocbf_gains)."""
    if sc.method == "hocbf":
        return hocbf_gains(sc.hocbf_gains)
    return pole_placement_gains(sc.poles)


def invariant_pole(sc) -> float:
    """p of the pair barrier's invariant set {h >= 0, h_dot + p h >= 0}, 1/s: the ECBF's
    faster pole (erratum 14), the HOCBF's g1 (its psi_1 >= 0); the potential fields have
    no invariant set (inf: only a start inside is refused)."""
    if sc.method == "hocbf":
        return float(sc.hocbf_gains[0])
    if sc.method == "apf":
        return float("inf")
    return float(-min(sc.poles))


def sensing_pole(sc) -> float:
    """p of the sensing radius's rule (neighbours.radius_needed): the invariant set's, the
    ECBF's faster pole for the potential fields (which have none)."""
    return float(-min(sc.poles)) if sc.method == "apf" else invariant_pole(sc)


def build_safety(cfg: ScenarioConfig, team: TeamStart, disturbance_bound: float,
                 allow_unsafe_start: bool, problems):  # fmt: skip
    """The filter's metric, gains K (51) and static barriers, and what starts outside the
    invariant set of the method's barrier (refused unless allowed)."""
    sc = cfg.safety
    metric = downwash_metric(sc.downwash_scale)
    gains = barrier_gains(sc)
    barriers = static_barriers(sc, metric, problems)
    unsafe_start: list[tuple[str, str]] = []
    literal = sc.input_form == "literal"
    if sc.enabled and sc.method == "braking" and team.positions_ok:
        usable = braking_problems(
            team.alpha, cfg.team.gravity, literal, metric, barriers, sc.braking_fraction,
            disturbance_bound, len(sc.walls),
        )  # fmt: skip
        problems.extend(usable)
        if not usable:
            unsafe_start = unsafe_braking_starts(
                team.positions, team.velocities, team.alpha, cfg.team.gravity, literal,
                metric, sc.safe_distance_m, barriers, sc.braking_fraction, disturbance_bound,
                len(sc.walls),
            )  # fmt: skip
    elif sc.enabled and team.positions_ok:
        pole = invariant_pole(sc)
        x, v = team.positions, team.velocities
        unsafe_start = unsafe_pair_starts(x, v, metric, sc.safe_distance_m, pole, sc.method)
        unsafe_start += unsafe_barrier_starts(barriers, x, v, pole, len(sc.walls), sc.method)
    if not allow_unsafe_start:
        problems.extend(unsafe_start)
    if sc.enabled and sc.input_form == "literal" and np.any(team.alpha < cfg.team.gravity):
        problems.append(
            (
                "safety.alpha",
                (
                    "with input_form = 'literal' the bound "
                    "||u||_inf <= alpha needs alpha >= g "
                    f"= {cfg.team.gravity} to hover (u_z "
                    "carries gravity, docs/design.md erratum 5)"
                ),
            )
        )
    if sc.enabled and sc.method == "centralized":
        problems.extend(centralized_problems(cfg))
    return metric, gains, barriers, unsafe_start


def centralized_problems(cfg: ScenarioConfig) -> list[tuple[str, str]]:
    """Where the centralized filter (control.central) cannot run: one computer holds every
    follower's state of this period, so no delayed or lost links; its driver
    (sim.central) steps the simulator's own plants, not RotorPy's lock-step."""
    out = []
    cc = cfg.comms
    if cc.delay_s or cc.jitter_s or cc.loss:
        out.append(("safety.method", "centralized needs ideal links (comms.delay_s, "
                    "jitter_s and loss 0): one computer holds every follower's state"))  # fmt: skip
    if cfg.plant == "rotorpy":
        out.append(("safety.method", "centralized runs on the simulator's plants "
                    "(translational, rigid_body), not plant = \"rotorpy\""))  # fmt: skip
    return out


def check_sensing(
    cfg: ScenarioConfig, team: TeamStart, metric, disturbance_bound, control_dt, problems
):
    """A sensing radius with a speed bound must be large enough for it (neighbours.py)."""
    sc = cfg.safety
    if sc.sensing_max_speed_m_s is None:
        return
    if sc.sensing_radius_m is None:
        problems.append(("safety.sensing_max_speed_m_s", "needs safety.sensing_radius_m"))
        return
    v_bar = float(sc.sensing_max_speed_m_s)
    # ||a||_2 <= sqrt(3) ||a||_inf; the plant adds Delta and its drag -rho v
    a_bar = float(np.sqrt(3.0) * team.alpha.max() + disturbance_bound + team.drag.max() * v_bar)
    if sc.input_form == "literal":
        a_bar += cfg.team.gravity
    needed = radius_needed(v_bar, a_bar, metric, sc.safe_distance_m, sensing_pole(sc),
                           control_dt)  # fmt: skip
    if sc.sensing_radius_m < needed:
        problems.append((
            "safety.sensing_radius_m",
            f"= {sc.sensing_radius_m:g} m is below the {needed:.3g} m that speeds up to "
            f"{v_bar:g} m/s need (accelerations up to {a_bar:.3g} m/s^2, control period "
            f"{control_dt:g} s; docs/implementation-notes.md)",
        ))  # fmt: skip


#: The history of broadcasts a delayed or lossy link model keeps may take this much memory.
MAX_COMMS_HISTORY_BYTES = 2**30


def link_settings(cc) -> LinkSettings:
    """The link model of a ``[comms]`` section (:class:`~safehull.config.schema.CommsConfig`)."""
    return LinkSettings(float(cc.delay_s), float(cc.jitter_s), float(cc.loss),
                        float(cc.position_noise_m), float(cc.velocity_noise_m_s),
                        float(cc.hold_s))  # fmt: skip


def build_links(cfg: ScenarioConfig, control_dt: float, problems) -> LinkSettings:
    """The link model (safehull.sim.comms); its history must fit its memory budget."""
    links = link_settings(cfg.comms)
    window = history_window(links.delay, links.jitter, links.hold, control_dt)
    size = window * cfg.team.n_followers * 9 * 8
    if size > MAX_COMMS_HISTORY_BYTES and (links.delay or links.jitter or links.loss):
        problems.append((
            "comms.hold_s",
            f"keeping {window} control samples of broadcasts ({size / 2**30:.3g} GiB) for "
            f"delay_s + jitter_s + hold_s exceeds {MAX_COMMS_HISTORY_BYTES / 2**30:g} GiB: "
            "shorten hold_s",
        ))  # fmt: skip
    return links
