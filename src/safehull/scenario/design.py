"""The team's controller design derived from a Scenario, once (Scenario.controller)."""

from __future__ import annotations

import numpy as np

from safehull.control.braking import SAFETY_METHODS
from safehull.control.ecbf import (
    INPUT_FORMS,
    MARGIN_MODES,
)
from safehull.control.eso import eso_discretization
from safehull.control.fto import FTO_MODES
from safehull.control.staleness import STALE_ROWS
from safehull.control.team import TeamDesign, team_design


def derive_team_design(scenario) -> TeamDesign:
    """The team's :class:`~safehull.control.team.TeamDesign`, derived once per scenario
    (see :attr:`Scenario.controller`): the simulator reads the design from here, not from
    the file's configuration."""
    cfg = scenario.config
    graph = scenario.graph
    phi, gamma = eso_discretization(scenario.eso_bandwidth, scenario.control_dt)
    oc, sc = cfg.observers, cfg.safety
    return team_design(
        graph.adjacency,
        graph.n_followers,
        eso_phi=phi,
        eso_gamma=gamma,
        eso_omega=np.ascontiguousarray(scenario.eso_bandwidth, dtype=float),
        eso_dt=float(scenario.control_dt),
        drag=np.ascontiguousarray(scenario.drag),
        gravity=np.array([0.0, 0.0, -cfg.team.gravity]),
        fto_k1=float(oc.fto_k1),
        fto_k2=float(oc.fto_k2),
        fto_exponent=float(oc.fto_exponent),
        fto_mode=FTO_MODES[oc.fto_mode],
        fto_boundary=float(oc.fto_boundary),
        k3=float(cfg.nominal.k3),
        k4=float(cfg.nominal.k4),
        safety_enabled=bool(sc.enabled),
        safe_distance=float(sc.safe_distance_m),
        metric=scenario.metric.copy(),
        gain_h=float(scenario.ecbf_gains[0]),
        gain_hdot=float(scenario.ecbf_gains[1]),
        alpha=scenario.alpha.astype(float).copy(),
        input_form=INPUT_FORMS[sc.input_form],
        margin_mode=MARGIN_MODES[sc.disturbance_margin],
        disturbance_bound=float(scenario.disturbance_bound),
        eso_error_bound=float(scenario.eso_error_bound),
        eso_settle_time=float(scenario.eso_settle_time),
        sensing_radius=float(sc.sensing_radius_m) if sc.sensing_radius_m else np.inf,
        barriers=np.ascontiguousarray(scenario.barriers),
        method=SAFETY_METHODS[sc.method],
        braking_fraction=float(sc.braking_fraction),
        braking_gain=float(sc.braking_gain),
        braking_buffer=float(sc.braking_buffer_m),
        deadlock_resolve=bool(sc.deadlock.resolve),
        deadlock_speed=float(sc.deadlock.speed_m_s),
        deadlock_push=float(sc.deadlock.push_m_s2),
        deadlock_after=float(sc.deadlock.after_s),
        deadlock_turn=float(np.radians(sc.deadlock.turn_deg)),
        deadlock_hold=float(sc.deadlock.hold_s),
        stale_rows=STALE_ROWS[cfg.comms.stale_rows],
        apf_gain=float(sc.apf_gain),
        apf_range=float(sc.apf_range_m),
    )
