"""Building the loop's parts from a Scenario's derived design, once: initial state, team,
plant, world, clock."""

from __future__ import annotations

import numpy as np

from safehull.control.deadlock import make_escape
from safehull.control.follower import make_scratch
from safehull.control.messages import make_heard
from safehull.control.qp_warm import make_active_sets
from safehull.control.team import all_others, make_report
from safehull.leaders import leader_table
from safehull.plant.disturbance import (
    make_oscillator,
    total_disturbance,
)
from safehull.plant.rigid_body import hover_rotor_speed
from safehull.sim.comms import make_comms
from safehull.sim.plant_types import (
    PEER_VEHICLES,
    POINT_MASS_EULER,
    POINT_MASS_RK4,
    RIGID_BODY,
    make_plant_of,
)
from safehull.sim.recorder import (
    empty_log,
    make_recorder,
)
from safehull.sim.state import (
    Bus,
    Clock,
    ControllerState,
    PlantState,
    Setup,
    SimState,
    Team,
    World,
)


def initial_state(scenario) -> SimState:
    """State at t = 0. The ESO starts at the measurement: x_hat(0) = x(0), v_hat(0) = v(0),
    Delta_hat(0) = 0 (erratum 15; from v_hat(0) = 0 a moving start breaks zeta_1
    after T_1)."""
    n = scenario.n_followers
    m = scenario.graph.n_leaders
    eso = np.zeros((n, 3, 3))
    eso[:, :, 0] = scenario.initial_position
    eso[:, :, 1] = scenario.initial_velocity
    delta = np.zeros((3, n, 3))
    delta[0] = total_disturbance(
        scenario.disturbance, scenario.fan, np.array([0.0]), scenario.initial_position[None]
    )[0]
    vp = scenario.vehicle
    yaw = scenario.yaw
    heading = np.array(
        [[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0.0, 0.0, 1.0]]
    )
    R = np.tile(heading, (n, 1, 1))
    rotors = np.zeros((n, 4))
    thrust = np.zeros(n)
    if vp is not None:
        # Airborne vehicles start in hover, grounded ones at idle.
        hover = hover_rotor_speed(vp, scenario.gravity)
        grounded = scenario.initial_position[:, 2] <= 0.0
        rotors[:] = np.where(grounded, vp.rotor_speed_min, hover)[:, None]
        thrust[:] = np.where(grounded, vp.thrust_min, vp.mass * scenario.gravity)
    plant = PlantState(
        x=scenario.initial_position.copy(),
        v=scenario.initial_velocity.copy(),
        delta=delta,
        R=R,
        omega=np.zeros((n, 3)),
        rotors=rotors,
        rotor_cmd=rotors.copy(),
        attitude_error=np.zeros(3),
    )
    controller = ControllerState(
        eso=eso,
        vhat=scenario.fto_initial.copy(),
        u=np.zeros((n, 3)),
        u_nominal=np.zeros((n, 3)),
        R_d=R.copy(),
        thrust=thrust,
        report=make_report(n),
        escape=make_escape(n),
        active_sets=make_active_sets(n),
    )
    bus = Bus(*(np.zeros((n, 3)) for _ in range(3)), *(np.zeros((m, 3)) for _ in range(3)),
              np.zeros(n))  # fmt: skip
    return SimState(plant, controller, bus, make_recorder(n))


def copy_state(state: SimState) -> SimState:
    """A deep copy (for a dry run that compiles without touching the real state)."""

    def copy(part):
        return type(part)(*(copy(a) if isinstance(a, tuple) else a.copy() for a in part))

    return copy(state)


#: Sensing-list room per follower in teams too large for all pairs (an overflow is counted).
SENSING_ROOM = 128


def make_team(scenario) -> Team:
    """The controllers' fixed parts for a scenario. With an infinite sensing radius every
    follower may sense every other; with a finite one the candidates are those within it,
    from the grid (:mod:`safehull.neighbours`) every control period."""
    design = scenario.controller
    n = scenario.n_followers
    grid = bool(np.isfinite(design.sensing_radius))
    if grid:
        room = n * min(max(n - 1, 0), SENSING_ROOM)
        sensed_ptr, sensed_index = np.zeros(n + 1, np.int64), np.zeros(max(room, 1), np.int64)
        max_sensed = max(n - 1, 0)  # one follower may see them all: its inbox has room
    else:
        sensed_ptr, sensed_index = all_others(n)
        max_sensed = int(np.diff(sensed_ptr).max(initial=0))
    max_neighbours = int(np.diff(design.neighbour_ptr).max(initial=0))
    max_leaders = int(np.diff(design.leader_ptr).max(initial=0))
    return Team(
        design, sensed_ptr, sensed_index, make_heard(max_neighbours, max_leaders, max_sensed),
        make_scratch(max_sensed + len(design.barriers)), grid, np.zeros((n, 3), np.int64),
        np.zeros(n, np.int64), np.zeros(n, np.int64), np.zeros(n, np.int64),
        np.zeros((n, 3)), np.zeros(3, np.int64),
        scenario.sensing_max_speed,
    )  # fmt: skip


def make_plant(scenario):
    """The plant's type and constants, chosen once."""
    gravity = np.array([0.0, 0.0, -scenario.gravity])
    if scenario.plant == "rotorpy":
        return make_plant_of(PEER_VEHICLES, gravity, scenario.drag, scenario.vehicle,
                             yaw=scenario.yaw)  # fmt: skip
    if scenario.vehicle is not None:
        return make_plant_of(RIGID_BODY, gravity, scenario.drag, scenario.vehicle,
                             scenario.attitude_every, scenario.yaw, scenario.ground)  # fmt: skip
    kind = POINT_MASS_RK4 if scenario.integrator == "rk4" else POINT_MASS_EULER
    return make_plant_of(kind, gravity, scenario.drag)


def make_world(scenario) -> World:
    d = scenario.disturbance
    oscillator = make_oscillator(d, 0.5 * scenario.dt)
    comms = make_comms(scenario.links, scenario.n_followers, scenario.control_dt,
                       scenario.seed)  # fmt: skip
    return World(d.constant, d.amplitude, d.frequency, d.phase, scenario.fan, oscillator,
                 leader_table(scenario.maneuver), comms)  # fmt: skip


def make_clock(scenario) -> Clock:
    return Clock(int(scenario.steps), float(scenario.dt), int(scenario.control_every),
                 float(scenario.control_dt), int(scenario.log_every), 0)  # fmt: skip


def setup(scenario, log_rows: int | None = None) -> Setup:
    """The loop's parts; the log holds the whole run, or ``log_rows`` samples (a buffer)."""
    clock = make_clock(scenario)
    rows = scenario.log_samples if log_rows is None else log_rows
    return Setup(
        clock, make_plant(scenario), make_world(scenario), make_team(scenario),
        initial_state(scenario), empty_log(rows, scenario.n_followers),
    )  # fmt: skip
