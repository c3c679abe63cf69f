"""The simulator's state, in three parts (plant, controllers with their bus, recorder), and the
fixed parts a loop is built from; log sizing."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from safehull.control.team import TeamDesign
from safehull.log_layout import LOG_BYTES_PER_FOLLOWER, TIME_BYTES
from safehull.sim.recorder import (
    Recorder,
    SimLog,
)


class PlantState(NamedTuple):
    """The vehicles' true state (N followers)."""

    x: np.ndarray  # (N, 3) position, m
    v: np.ndarray  # (N, 3) velocity, m/s
    delta: np.ndarray  # (3, N, 3) Delta at t, t + dt/2, t + dt, m/s^2
    R: np.ndarray  # (N, 3, 3) attitude, body to world (rigid body; identity otherwise)
    omega: np.ndarray  # (N, 3) body rates, rad/s
    rotors: np.ndarray  # (N, 4) rotor speeds, rad/s
    rotor_cmd: np.ndarray  # (N, 4) held rotor speed commands
    attitude_error: np.ndarray  # (3,) scratch


class ControllerState(NamedTuple):
    """The controllers' own states, their commands and the last tick's outcomes."""

    eso: np.ndarray  # (N, 3, 3) ESO states per axis [x_hat, v_hat, Delta_hat]
    vhat: np.ndarray  # (N, 3) FTO estimates, m/s
    u: np.ndarray  # (N, 3) applied (held) command, m/s^2
    u_nominal: np.ndarray  # (N, 3)
    R_d: np.ndarray  # (N, 3, 3) desired attitude from (3)-(4)
    thrust: np.ndarray  # (N,) collective thrust command, N
    report: tuple  # control.team.TeamReport of the last tick
    escape: np.ndarray  # (N, ESCAPE_WIDTH) deadlock states (control.deadlock)
    active_sets: np.ndarray  # (N, ACTIVE_SET_WIDTH) int64 QPs' last active sets (qp_warm)


class Bus(NamedTuple):
    """What is broadcast for the current control period."""

    x: np.ndarray  # (N, 3) measured positions
    v: np.ndarray  # (N, 3)
    vhat: np.ndarray  # (N, 3) FTO estimates
    leader_p: np.ndarray  # (M, 3) leaders at the current control sample
    leader_q: np.ndarray
    leader_r: np.ndarray  # their accelerations (the leader script's; no follower reads it)
    age: np.ndarray  # (N,) zeros: the broadcast is this period's (the ideal links' ages)


class SimState(NamedTuple):
    plant: PlantState
    controller: ControllerState
    bus: Bus
    recorder: Recorder


class Team(NamedTuple):
    """The controllers' fixed parts: design, sensing candidates, inbox and scratch."""

    design: TeamDesign
    sensed_ptr: np.ndarray  # (N + 1,) CSR sensing candidates
    sensed_index: np.ndarray
    heard: tuple  # control.messages.Heard
    scratch: tuple  # control.follower.FollowerScratch
    grid: bool  # a finite sensing radius: candidates from the grid every control period
    grid_cells: np.ndarray  # (N, 3) int64 scratch of sensing.grid_candidates
    grid_keys: np.ndarray  # (N,) int64, the same
    grid_order: np.ndarray
    grid_sorted: np.ndarray
    grid_anchor: np.ndarray  # (N, 3) positions at the last build of the lists
    grid_state: np.ndarray  # (3,) int64: built, entries needed, builds
    max_speed: float  # v_bar the radius was checked for (inf: none), m/s


class Clock(NamedTuple):
    steps: int  # plant steps of the run
    dt: float  # plant step, s
    control_every: int  # plant steps per control period
    control_dt: float  # control period, s
    log_every: int  # plant steps per log sample
    log_base: int  # the sample that row 0 of the log holds (a streamed log's chunk), else 0
    #: the control periods are run by the caller (sim.central: the team's QP between the
    #: laws and the plant); the loop only steps the plant, the metrics and the log
    external_control: bool = False


class World(NamedTuple):
    """What acts on the team from outside: Delta(t, x) and the leaders' script."""

    constant: np.ndarray
    amplitude: np.ndarray
    frequency: np.ndarray
    phase: np.ndarray
    fan: tuple  # plant.disturbance.Fan
    oscillator: tuple  # its Oscillator for the half step dt / 2, re-anchored every RESYNC_STEPS
    leaders: tuple  # LeaderTable
    comms: tuple  # safehull.sim.comms.Comms: delays, losses and noise between the followers


class Setup(NamedTuple):
    """Everything a loop needs, built once from a scenario."""

    clock: Clock
    plant: tuple
    world: World
    team: Team
    state: SimState
    log: SimLog


class EngineRun(NamedTuple):
    """What :func:`run_engine` returns."""

    log: SimLog | None  # the whole log; None when it was streamed to a sink
    state: SimState
    code: int
    steps_done: int
    wall_time_s: float
    compile_time_s: float
    samples: int  # log samples that hold data


def kept_samples(log: SimLog, k_reached: int, log_every: int) -> int:
    """Log samples that hold data when a run stops at step ``k_reached``."""
    return min(log.t.shape[0], (k_reached - 1) // log_every + 1 if k_reached > 0 else 0)


#: A streamed log's buffer holds about this many bytes (chunks of whole samples).
STREAM_BUFFER_BYTES = 64 * 2**20


def stream_buffer_samples(n_followers: int) -> int:
    """Samples per chunk of a streamed log: about STREAM_BUFFER_BYTES of buffer."""
    per_sample = n_followers * LOG_BYTES_PER_FOLLOWER + TIME_BYTES
    return max(1, STREAM_BUFFER_BYTES // per_sample)
