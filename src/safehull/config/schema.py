"""The scenario file format: pydantic models of every section, and the errors of a file.

Only this module knows the format's keys and types; :mod:`safehull.scenario.model` derives the
design from a validated :class:`ScenarioConfig`. Every problem becomes one line
``key: reason`` in a :class:`ScenarioError`.
"""

from __future__ import annotations

from typing import Annotated, Literal

from annotated_types import Len
from pydantic import BaseModel, ConfigDict, Field

Vec3 = Annotated[list[float], Len(3, 3)]
Positive = Annotated[float, Field(gt=0)]
NonNegative = Annotated[float, Field(ge=0)]


class _Model(BaseModel):
    model_config = ConfigDict(strict=True, extra="forbid", allow_inf_nan=False)


class TimeConfig(_Model):
    """Horizon, steps and logging."""

    horizon_s: Positive
    dt_s: Positive = 1e-3
    control_dt_s: Positive | None = None
    integrator: Literal["rk4", "euler"] = "rk4"
    log_dt_s: Positive = 0.01


class FormationConfig(_Model):
    """Followers on a lattice: ``columns`` per row (default ceil(sqrt(N / layers))),
    rows in +y, ``layers`` stacked in +z, ``spacing_m`` apart, centred on ``center``;
    follower 1 at the lowest corner."""

    kind: Literal["lattice"]
    spacing_m: Positive
    center: Vec3
    columns: Annotated[int, Field(ge=1)] | None = None
    layers: Annotated[int, Field(ge=1)] = 1


class TeamConfig(_Model):
    """The followers and their translational model (2)."""

    n_followers: Annotated[int, Field(ge=1, le=100_000)]
    mass_kg: Positive = 0.3
    gravity: Positive = 9.8
    drag: Vec3 | list[Vec3] = Field(default_factory=lambda: [0.0, 0.0, 0.0])
    initial_position: list[Vec3] | None = None
    #: instead of initial_position: the followers on a lattice
    formation: FormationConfig | None = None
    initial_velocity: list[Vec3] | None = None


class GeneratorConfig(_Model):
    """A generated graph (graph.generated_edges): follower links by kind, and each leader
    heard by its ``leader_links`` nearest followers at the start."""

    kind: Literal["chain", "ring", "k_nearest", "random_geometric", "file"]
    k: Annotated[int, Field(ge=1, le=64)] = 4
    radius_m: Positive | None = None
    leader_links: Annotated[int, Field(ge=1)] = 1
    leader_weights: Literal["nearest", "barycentric"] = "nearest"
    weight: Positive = 1.0
    path: str | None = None  # kind = "file": relative to the scenario file's folder


class GraphConfig(_Model):
    """Edges ``[from, to]`` or ``[from, to, weight]`` in the paper's 1-based numbering
    (followers 1..N, leaders N+1..N+M), or with leaders by name: ``["L2", 3]``; and/or a
    generator for large teams."""

    edges: list[Annotated[list[float | str], Len(2, 3)]] = Field(default_factory=list)
    generator: GeneratorConfig | None = None
    mirror_follower_edges: bool = True


class MoveConfig(_Model):
    kind: Literal["move"]
    start: NonNegative
    end: NonNegative
    delta: Vec3


class VelocityRampConfig(_Model):
    kind: Literal["velocity_ramp"]
    start: NonNegative
    end: NonNegative
    velocity: Vec3


class WeaveConfig(_Model):
    kind: Literal["weave"]
    start: NonNegative
    end: NonNegative
    amplitude: Vec3
    frequency: Positive
    phase: float = 0.0
    rise: Positive = 1.0
    fall: Positive = 1.0


class MorphConfig(_Model):
    kind: Literal["morph"]
    start: NonNegative
    end: NonNegative
    shape: list[Vec3]


class RotateConfig(_Model):
    """Rigid rotation of the formation (the leader offsets) about an axis through its
    center by ``angle_deg`` over [start, end]: the hull turns without shrinking."""

    kind: Literal["rotate"]
    start: NonNegative
    end: NonNegative
    angle_deg: float
    axis: Vec3 = Field(default_factory=lambda: [0.0, 0.0, 1.0])


PrimitiveConfig = Annotated[
    MoveConfig | VelocityRampConfig | WeaveConfig | MorphConfig | RotateConfig,
    Field(discriminator="kind"),
]


class LeadersConfig(_Model):
    """Virtual leaders (5) as a maneuver script."""

    r_bar: Positive
    center: Vec3
    shape: list[Vec3]
    maneuver: list[PrimitiveConfig] = Field(default_factory=list)


class SinusoidConfig(_Model):
    amplitude: Vec3
    frequency: Vec3
    phase_multiplier: float = 1.0


class RandomDisturbanceConfig(_Model):
    rms: Vec3
    band: Annotated[list[Positive], Len(2, 2)] = Field(default_factory=lambda: [0.1, 2.0])
    components: Annotated[int, Field(ge=1, le=512)] = 16


class GustConfig(_Model):
    amplitude: NonNegative
    frequency: NonNegative
    phase: float = 0.0


class FanConfig(_Model):
    """A localized gusty horizontal jet (see plant.disturbance.Fan)."""

    position: Vec3
    direction: Vec3
    strength: NonNegative
    radius_m: Positive = 1.0
    onset_m: Positive = 0.5
    gusts: list[GustConfig] = Field(default_factory=list)
    speed_bound_mps: Positive = 3.0


class DisturbanceConfig(_Model):
    """Lumped disturbance Delta_i (2): constant + sinusoids + band-limited random + fan."""

    constant: Vec3 = Field(default_factory=lambda: [0.0, 0.0, 0.0])
    follower_phase_step: Vec3 = Field(default_factory=lambda: [0.0, 0.0, 0.0])
    follower_phase_offset: Vec3 = Field(default_factory=lambda: [0.0, 0.0, 0.0])
    sinusoids: list[SinusoidConfig] = Field(default_factory=list)
    random: RandomDisturbanceConfig | None = None
    fan: FanConfig | None = None


class ObserversConfig(_Model):
    """ESO (17) and FTO (24) settings."""

    eso_bandwidth: Positive | Vec3 = 20.0
    fto_k1: Positive = 1.0
    fto_k2: Positive = 4.0
    fto_exponent: Annotated[float, Field(gt=1)] = 2.0
    fto_mode: Literal["sgn", "boundary_layer", "implicit"] = "sgn"
    fto_boundary: Positive = 0.05
    fto_initial: list[Vec3] | None = None
    fto_settle_tolerance: Positive = 0.05


class NominalConfig(_Model):
    """Backstepping gains (39), (41) and the nu of Theorem 3.4 (42)."""

    k3: Positive = 3.0
    k4: Positive = 3.0
    nu1: Positive = 1.0
    nu2: Positive = 1.0


class WallConfig(_Model):
    """A wall: the half-space ``normal . x <= offset_m`` (the followers stay on that side),
    or a vertical wall segment from ``start`` to ``end`` (x, y in m) of half thickness
    ``thickness_m`` / 2, with round ends (a capsule; it can be passed around)."""

    normal: Vec3 | None = None
    offset_m: float | None = None
    start: Annotated[list[float], Len(2, 2)] | None = None
    end: Annotated[list[float], Len(2, 2)] | None = None
    thickness_m: NonNegative = 0.0


class ObstacleConfig(_Model):
    """A static obstacle: a sphere, or a vertical cylinder through ``center`` (z ignored)."""

    kind: Literal["sphere", "cylinder"]
    center: Vec3
    radius_m: Positive


class DeadlockConfig(_Model):
    """Deadlock detection and its resolution (control.deadlock)."""

    #: turn the nominal command when stalled (detection and its metrics run regardless)
    resolve: bool = False
    #: stalled: slower than this, m/s ...
    speed_m_s: Positive = 0.1
    #: ... while the nominal command asks for more than this, m/s^2, and the filter takes
    #: at least half of it away
    push_m_s2: Positive = 0.2
    #: stalled this long: a deadlock, s
    after_s: Positive = 1.0
    #: the turn of the nominal command while escaping (counter-clockwise about z), degrees
    turn_deg: Annotated[float, Field(gt=0, lt=180)] = 60.0
    #: how long an escape lasts, s
    hold_s: Positive = 2.0


class SafetyConfig(_Model):
    """The safety filter (62): ECBF (48)-(61) or braking (B1)-(B6) rows, with walls and
    obstacles (control.barriers)."""

    enabled: bool = True
    safe_distance_m: Positive = 2.0
    downwash_scale: Annotated[float, Field(ge=1)] = 1.5
    poles: Annotated[list[Annotated[float, Field(lt=0)]], Len(2, 2)] = Field(
        default_factory=lambda: [-1.0, -2.0]
    )
    alpha: Positive | list[Positive] = 5.0
    input_form: Literal["acceleration", "literal"] = "acceleration"
    disturbance_margin: Literal["worst_case", "estimate"] = "worst_case"
    disturbance_bound: NonNegative | None = None
    sensing_radius_m: Positive | None = None
    #: every follower's speed bound v_bar: with it the radius is checked (neighbours.py)
    sensing_max_speed_m_s: Positive | None = None
    # Every barrier is a row of every follower's QP: bounded so that the exact path of an
    # infeasible QP (enumeration, polynomial in the rows near the box) stays cheap.
    walls: Annotated[list[WallConfig], Len(0, 128)] = Field(default_factory=list)
    obstacles: Annotated[list[ObstacleConfig], Len(0, 128)] = Field(default_factory=list)
    #: the barrier the rows are built on: the paper's ECBF (48)-(61), the classical HOCBF
    #: (the same rows from class-K gains), the braking-distance barrier that accounts for
    #: the input box (control.braking, (B1)-(B8)), or the baselines: artificial potential
    #: fields (control.apf) and buffered Voronoi cells (control.bvc); or the paper's pair
    #: rows kept whole in one QP for the team (control.central: the simulator, ideal links)
    method: Literal["ecbf", "hocbf", "braking", "apf", "bvc", "centralized"] = "ecbf"
    #: apf: k of the repulsive potential U = k/2 (1/g - 1/g0)^2 (APF1), m^4/s^2, and g0,
    #: the gap to D_s (or to a wall's or an obstacle's keep-out) at which it starts, m
    apf_gain: Positive = 0.5
    apf_range_m: Positive = 2.0
    #: hocbf: g1, g2 of the linear class-K functions on h and on psi_1 = h_dot + g1 h, 1/s:
    #: the ECBF's rows with K = [g1 g2, g1 + g2], the start set psi_1(0) >= 0
    #: (control.ecbf.hocbf_gains, docs/safety-methods.md)
    hocbf_gains: Annotated[list[Positive], Len(2, 2)] = Field(default_factory=lambda: [1.0, 2.0])
    #: braking: the fraction f of the box the barrier counts on for braking (B3)
    braking_fraction: Annotated[float, Field(gt=0, le=1)] = 0.8
    #: braking: kappa of dh_B/dt >= -kappa h_B (B2), 1/s
    braking_gain: Positive = 2.0
    #: braking: delta of (B7), the distance the rows keep above D_s and above the walls'
    #: and obstacles' surfaces, m: what the rows cannot see between two control samples and
    #: what a relaxed pair row gives up in a crowd stay outside D_s (docs/safety-methods.md)
    braking_buffer_m: NonNegative = 0.0
    deadlock: DeadlockConfig = Field(default_factory=DeadlockConfig)
    #: a run that loses a margin is still reported ``unsafe``, but exits 0 (a baseline
    #: expected to collide, such as the paper's Case 1 without the filter)
    allow_unsafe: bool = False


class VehicleConfig(_Model):
    """Rigid-body vehicle (1) and its attitude loop, for ``plant = "rigid_body"``.

    A symmetric X quadrotor: rotor r sits at (d/sqrt 2)(+-1, +-1) in the order (+,+), (+,-),
    (-,-), (-,+) (body x forward, y left; RotorPy's order), d = ``arm_length_m``.
    """

    inertia: Annotated[list[Positive], Len(3, 3)]
    arm_length_m: Positive
    rotor_directions: Annotated[list[Literal[-1, 1]], Len(4, 4)] = Field(
        default_factory=lambda: [1, -1, 1, -1]
    )
    k_thrust: Positive
    k_moment: Positive
    rotor_speed_min: NonNegative = 0.0
    rotor_speed_max: Positive
    motor_tau_s: NonNegative = 0.0
    kp_att: Positive | Vec3 = 544.0
    kd_att: Positive | Vec3 = 46.64
    tilt_max_deg: Annotated[float, Field(gt=0, lt=90)] = 45.0
    attitude_dt_s: Positive | None = None
    yaw_deg: float = 0.0
    ground: bool = False


class RotorPyWindConfig(_Model):
    kind: str
    args: dict[str, float | list[float]] = Field(default_factory=dict)


class RotorPyConfig(_Model):
    """RotorPy as the plant (``plant = "rotorpy"``): a parameter set shipped with RotorPy."""

    parameter_set: str = "hummingbird"
    overrides: dict[str, float] = Field(default_factory=dict)
    aero: bool = False
    wind: RotorPyWindConfig | None = None
    tilt_max_deg: Annotated[float, Field(gt=0, lt=90)] = 45.0
    yaw_deg: float = 0.0


class MetricsConfig(_Model):
    transient_s: NonNegative | None = None


class CommsConfig(_Model):
    """Follower-to-follower messages and measurements in the simulator (safehull.sim.comms):
    each message delayed by max(0, delay_s + U(-jitter_s, jitter_s)), lost with
    probability ``loss`` per receiving link, the newest arrived one held; positions and
    velocities measured with Gaussian noise (standard deviation per axis). Draws from the
    scenario's ``seed``."""

    delay_s: NonNegative = 0.0
    jitter_s: NonNegative = 0.0
    loss: Annotated[float, Field(ge=0, lt=1)] = 0.0
    position_noise_m: NonNegative = 0.0
    velocity_noise_m_s: NonNegative = 0.0
    hold_s: Positive = 1.0  # how long back a follower's newest message of another is kept
    # The safety rows on a message that is not this tick's (control.staleness):
    # "as_received" (the message as it is), "advanced" (moved by its age at its velocity),
    # "robust" (advanced, and the ECBF rows lowered by the margin that bounds what the age
    # can hide: the pair's true condition (59) holds while both meet their rows).
    stale_rows: Literal["as_received", "advanced", "robust"] = "as_received"


class ScenarioConfig(_Model):
    """A whole scenario file."""

    name: Annotated[str, Field(min_length=1, max_length=200, pattern=r"^[^\x00-\x1f\x7f]*$")]
    description: Annotated[str, Field(max_length=10_000)] = ""
    seed: Annotated[int, Field(ge=0)] = 0
    plant: Literal["translational", "rigid_body", "rotorpy"] = "translational"
    vehicle: VehicleConfig | None = None
    rotorpy: RotorPyConfig | None = None
    time: TimeConfig
    team: TeamConfig
    graph: GraphConfig
    leaders: LeadersConfig
    disturbance: DisturbanceConfig = Field(default_factory=DisturbanceConfig)
    observers: ObserversConfig = Field(default_factory=ObserversConfig)
    nominal: NominalConfig = Field(default_factory=NominalConfig)
    safety: SafetyConfig = Field(default_factory=SafetyConfig)
    metrics: MetricsConfig = Field(default_factory=MetricsConfig)
    comms: CommsConfig = Field(default_factory=CommsConfig)
