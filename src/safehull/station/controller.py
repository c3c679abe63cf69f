"""The station's controller: the simulator's compiled law on measured states.

Every tick the station hands it the latest state of every vehicle and the measured dt; it
runs :func:`safehull.control.team.follower_tick` for every follower on one snapshot (the
central station: what :func:`safehull.control.team.team_tick` does, with each infeasible
tick explained while its rows are at hand: :func:`explained_tick`, one compiled call) or
for its own followers only (per-vehicle mode, the others' estimates as last announced over
the peer link), and maps each command through (3)-(4) to an attitude setpoint and a normalized
thrust. Every infeasible period goes into the same event table as a simulation's
(:mod:`safehull.sim.infeasibility`: who, when, the smallest conflicting set of rows). A lost
vehicle becomes a vertical-cylinder obstacle for the others and leaves their sensing lists.
"""

from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np

from safehull.control.barriers import static_barrier_table
from safehull.control.deadlock import make_escape
from safehull.control.follower import make_scratch
from safehull.control.messages import make_heard
from safehull.control.qp import RELAXED
from safehull.control.qp_warm import make_active_sets
from safehull.control.team import follower_tick, make_report, record_outcome
from safehull.leaders import leader_table, leaders_at
from safehull.metrics.infeasibility import infeasibility_metrics
from safehull.scenario.observers import MAX_ESO_OMEGA_DT
from safehull.sim.counters import N_COUNTERS
from safehull.sim.infeasibility import make_event_table, note_outcome
from safehull.station import mavlink as ml


class LawNotFlyableError(ValueError):
    """The station cannot run this scenario's law: its rate is too slow for the ESO's
    bandwidth (omega * dt bound), or the filter is the simulator's team QP."""


class InfeasibleTable(NamedTuple):
    """The recorder fields :func:`~safehull.sim.infeasibility.note_outcome` writes: the
    counters (N_COUNTERS,) and the event table of
    :func:`~safehull.sim.infeasibility.make_event_table`."""

    counters: np.ndarray
    events: np.ndarray
    events_recorded: np.ndarray
    open_event: np.ndarray
    in_period: np.ndarray


@nb.njit(cache=True, forceinline=False)
def explained_tick(
    followers, t, dt, team, bus_x, bus_v, bus_vhat, bus_age, leader_p, leader_q, sensed_ptr,
    sensed_index, eso, vhat, escape, active_sets, heard, scratch, u, u_nominal, report, lost,
    explain, table,
):  # fmt: skip
    """The station's tick in one compiled call: for each follower in ``followers``, its
    law on the bus (:func:`~safehull.control.team.follower_tick`, jammed when its last tick
    was infeasible), its outcome into ``report`` and, while its rows are in the scratch,
    into the event table ``table`` (``explain``: the filter is on; lost vehicles are not
    explained). A Python loop over the followers cost ~0.15 ms of dispatch each (2 ms a
    tick for ten vehicles, measured): one call for the team, as the simulator."""
    for i in followers:
        outcome = follower_tick(i, t, dt, team, bus_x, bus_v, bus_vhat, bus_age, leader_p,
                                leader_q, sensed_ptr, sensed_index, eso[i], vhat[i], escape[i],
                                report.status[i] == RELAXED, active_sets[i], heard, scratch,
                                u[i], u_nominal[i])  # fmt: skip
        record_outcome(report, i, outcome, u[i])
        if explain and not lost[i]:
            note_outcome(t, i, outcome[0], outcome[2], outcome[3], scratch, sensed_ptr,
                         sensed_index, table)  # fmt: skip


class StationController:
    """The law of the followers in ``own`` (0-based) for ``scenario`` at ``rate_hz``, with
    the vehicles' hover throttles and tilt limits (from VEHICLES.toml)."""

    def __init__(self, scenario, rate_hz: float, own, per_vehicle: bool, hover_thrust, tilt):
        sc = scenario
        if sc.safety_enabled and sc.safety_method == "centralized":
            # The followers' own laws keep only the box there: flown without the team's
            # QP, nothing would keep the pairs apart.
            raise LawNotFlyableError(
                "safety.method = centralized runs in the simulator only (the station runs "
                "each follower's own filter): fly the scenario with another safety.method"
            )
        # The same bound the scenario checks for its own control period.
        omega_dt = float(sc.eso_bandwidth.max()) / rate_hz
        if omega_dt > MAX_ESO_OMEGA_DT:
            raise LawNotFlyableError(
                f"rate_hz = {rate_hz}: the ESO's bandwidth needs omega * dt <= "
                f"{MAX_ESO_OMEGA_DT} (got {omega_dt:.3g}); raise rate_hz"
            )
        self.scenario = sc
        self.own, self.per_vehicle = list(own), per_vehicle
        self.n = n = sc.n_followers
        m = sc.graph.n_leaders
        self.design = sc.controller
        self.base_barriers = self.design.barriers
        self.leaders = leader_table(sc.maneuver)
        self.leader_prq = [np.zeros((m, 3)) for _ in range(3)]
        self.eso = np.zeros((n, 3, 3))
        self.vhat = sc.fto_initial.copy()
        self.escape = make_escape(n)
        self.active_sets = make_active_sets(n)
        self.peer_vhat = sc.fto_initial.copy()  # the others' last announced v_hat_jd
        self.u = np.zeros((n, 3))
        # The vehicles' states are read as they arrive (state_age in the flight log): the
        # rows take them as current.
        self.age = np.zeros(n)
        self.u_nominal = np.zeros((n, 3))
        self.report = make_report(n)
        self.period = 1.0 / rate_hz
        self.infeasible = InfeasibleTable(counters=np.zeros(N_COUNTERS), **make_event_table(n))
        # A warm-up tick writes its outcomes here: it compiles the explanation, records none.
        self.warm_up_table = InfeasibleTable(counters=np.zeros(N_COUNTERS),
                                             **make_event_table(n, capacity=1))  # fmt: skip
        self.lost = np.zeros(n, dtype=bool)
        self.everyone = np.arange(n, dtype=np.int64)
        self.ticked = np.array(self.own, dtype=np.int64)
        self.heard = make_heard(n, m, n)
        self.scratch = make_scratch(n - 1 + len(self.base_barriers) + n)
        self.sense(np.zeros(n, dtype=bool))
        vp = sc.vehicle
        g = sc.gravity
        self.mass = vp.mass if vp is not None else float(sc.team_mass)
        self.hover_force = self.mass * g
        self.gravity = np.array([0.0, 0.0, -g])
        self.thrust_range = (
            (vp.thrust_min, vp.thrust_max) if vp is not None else (0.0, 2.0 * self.hover_force)
        )
        self.R_d = np.eye(3)
        self.q = np.zeros((n, 4))
        self.throttle = np.zeros(n)
        self.tilt = np.asarray(tilt, float)
        self.hover_thrust = np.asarray(hover_thrust, float)

    def sense(self, lost: np.ndarray) -> None:
        """Sensing candidates: every vehicle that is not lost."""
        alive = [j for j in range(self.n) if not lost[j]]
        ptr, index = [0], []
        for i in range(self.n):
            index += [j for j in alive if j != i]
            ptr.append(len(index))
        self.sensed_ptr = np.array(ptr, dtype=np.int64)
        self.sensed_index = np.array(index, dtype=np.int64)

    def treat_as_obstacles(self, lost: np.ndarray, positions: np.ndarray, margin: float):
        """Every lost vehicle a vertical cylinder through its last position, of radius
        D_s / 2 + ``margin``, for the others' filter; and out of their sensing lists."""
        sc = self.scenario
        ds = float(sc.safe_distance)
        # A vertical cylinder, not a sphere: the lost vehicle is landing straight down from
        # its last position, and the obstacle must cover that whole path.
        extra = [("cylinder", positions[j], 0.5 * ds + margin) for j in range(self.n) if lost[j]]
        rows = static_barrier_table([], extra, ds, sc.metric)
        self.design = self.design._replace(
            barriers=np.ascontiguousarray(np.vstack([self.base_barriers, rows]))
        )
        self.lost = np.asarray(lost, dtype=bool).copy()
        self.sense(lost)

    def tick(self, t: float, dt: float, x: np.ndarray, v: np.ndarray, dry: bool = False):
        """The law at mission time t on measured x, v (N, 3), ENU; ``dry`` leaves the
        observers' states as they are (a compiling warm-up)."""
        p, q, r = self.leader_prq
        leaders_at(self.leaders, t, p, q, r)
        eso, vhat = (self.eso.copy(), self.vhat.copy()) if dry else (self.eso, self.vhat)
        escape = self.escape.copy() if dry else self.escape
        active_sets = self.active_sets.copy() if dry else self.active_sets
        if self.per_vehicle:  # the others' estimates as last announced
            bus_vhat = self.peer_vhat.copy()
            for i in self.own:
                bus_vhat[i] = vhat[i]
        else:  # every follower on one snapshot: the order does not matter
            bus_vhat = vhat.copy()
        explained_tick(
            self.ticked if self.per_vehicle else self.everyone, t, dt, self.design, x, v,
            bus_vhat, self.age, p, q, self.sensed_ptr, self.sensed_index, eso, vhat, escape,
            active_sets, self.heard, self.scratch, self.u, self.u_nominal, self.report, self.lost,
            self.design.safety_enabled, self.warm_up_table if dry else self.infeasible,
        )  # fmt: skip

    def infeasibility(self) -> dict:
        """The flight's infeasible periods as a simulation's metrics name them
        (``infeasible_periods``, ``infeasible_events``, ``infeasible_events_unlisted``); an
        obstacle numbered past the scenario's own is a lost vehicle's cylinder."""
        return infeasibility_metrics(self.infeasible, self.scenario.n_walls, self.period)

    def attitude_setpoints(self, R: np.ndarray) -> None:
        """q and throttle of every vehicle for its command and measured attitude R."""
        ml.attitude_setpoints(
            self.u, R, self.mass, self.scenario.yaw, self.tilt, *self.thrust_range,
            self.hover_force, self.hover_thrust, self.R_d, self.q, self.throttle,
        )  # fmt: skip

    def start_observers(self, x0: np.ndarray, v0: np.ndarray) -> None:
        """The ESO at the measured start (erratum 15)."""
        self.eso[:, :, 0], self.eso[:, :, 1], self.eso[:, :, 2] = x0, v0, 0.0
