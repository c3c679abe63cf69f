"""VEHICLES.toml: which MAVLink vehicle flies which follower, and the station's settings.

    rate_hz = 100                     # the station's tick, 50-250 Hz
    setpoint = "attitude"             # or "acceleration" (SET_POSITION_TARGET_LOCAL_NED)
    stale_after_s = 0.2               # a vehicle's state (or a peer's message) older: lost
    state_rate_hz = 50                # asked of each vehicle's state messages
    quiet_streams = true              # and the streams it does not read stopped
    gc_frozen = true                  # no garbage collection while the mission flies
    # realtime_priority = 50          # SCHED_FIFO while it flies, where permitted
    # scheduler_slice_us = 100        # else a short scheduler slice (Linux 6.12+, no root)
    # cpu_affinity = [1]              # the cores the station runs on
    lost_action = "land"              # or "hold" (AUTO.LOITER) for a vehicle gone stale
    start_lead_s = 1.0                # per-vehicle: the start, this long after all are ready
    lost_margin_m = 0.5               # a lost vehicle is an obstacle of radius D_s/2 + this
    # signing_key_hex = "00ff..."     # 32 bytes: MAVLink 2 signing, both ways
    # arena = [[-4, -6, 0], [4, 4, 3]] # the flight volume (ENU, m)

    [[vehicle]]
    follower = 1                      # 1-based, as in the scenario
    endpoint = "udpout:127.0.0.1:14601"
    system_id = 1
    hover_thrust = 0.5                # PX4's MPC_THR_HOVER: normalised thrust at hover
    peer = "127.0.0.1:15001"          # per-vehicle mode: where this follower's own
                                      # process (safehull follower) hears the others

Validated like a scenario: one line per problem naming the key (exit 2).
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from safehull.config.errors import ScenarioError, pydantic_problems

_ENDPOINT = re.compile(r"^(udpin|udpout|tcp):([^:]+):(\d{1,5})$")
_PEER = re.compile(r"^([0-9.]+|localhost):(\d{1,5})$")
_LOOPBACK = ("127.0.0.1", "localhost", "::1")


class _Model(BaseModel):
    model_config = ConfigDict(strict=True, extra="forbid", allow_inf_nan=False)


class VehicleLink(_Model):
    follower: Annotated[int, Field(ge=1)]
    endpoint: str
    system_id: Annotated[int, Field(ge=1, le=254)]
    component_id: Annotated[int, Field(ge=0, le=255)] = 1
    hover_thrust: Annotated[float, Field(gt=0.05, lt=0.95)] = 0.5
    max_tilt_deg: Annotated[float, Field(gt=0.0, lt=80.0)] | None = None
    #: HOST:PORT (IPv4) where this follower's own process listens to the others
    #: (per-vehicle mode, ``safehull follower``); unused by the central station.
    peer: str | None = None


class VehiclesConfig(_Model):
    rate_hz: Annotated[float, Field(ge=50.0, le=250.0)] = 100.0
    setpoint: Literal["attitude", "acceleration"] = "attitude"
    gcs_system_id: Annotated[int, Field(ge=1, le=255)] = 255
    stale_after_s: Annotated[float, Field(gt=0.0, le=5.0)] = 0.2
    #: the rate asked of each vehicle's state messages (SET_MESSAGE_INTERVAL; PX4 streams
    #: LOCAL_POSITION_NED at 30 Hz on its onboard link unless asked)
    state_rate_hz: Annotated[float, Field(ge=10.0, le=250.0)] = 50.0
    #: ask each vehicle to stop the high-rate streams the station does not read (ATTITUDE
    #: at 100 Hz, HIGHRES_IMU, ...): PX4 applies it to the station's own link only
    quiet_streams: bool = True
    #: the mission's timing: Python's garbage collector frozen while it flies (the tick
    #: allocates nothing that needs it; a collection is a pause of milliseconds)
    gc_frozen: bool = True
    #: SCHED_FIFO at this priority (1-99) while it flies, if permitted (root, CAP_SYS_NICE
    #: or an rtprio limit); refused: an event, and it flies at normal priority
    realtime_priority: Annotated[int, Field(ge=1, le=99)] | None = None
    #: at normal priority, the scheduler slice asked for while it flies (microseconds,
    #: Linux 6.12+ EEVDF, no privilege needed): its tick preempts a busy process when due
    scheduler_slice_us: Annotated[int, Field(ge=100, le=100_000)] | None = None
    #: the cores the station may run on (os.sched_setaffinity), e.g. [1]
    cpu_affinity: list[Annotated[int, Field(ge=0)]] | None = None
    lost_margin_m: Annotated[float, Field(ge=0.0, le=10.0)] = 0.5
    jump_limit_m: Annotated[float, Field(gt=0.0, le=100.0)] = 1.0
    heartbeat_timeout_s: Annotated[float, Field(gt=0.0, le=120.0)] = 10.0
    command_retries: Annotated[int, Field(ge=1, le=10)] = 3
    ack_timeout_s: Annotated[float, Field(gt=0.0, le=10.0)] = 1.0
    prestream_s: Annotated[float, Field(ge=0.5, le=10.0)] = 1.0
    takeoff_timeout_s: Annotated[float, Field(gt=0.0, le=120.0)] = 20.0
    land_timeout_s: Annotated[float, Field(gt=0.0, le=300.0)] = 30.0
    start_lead_s: Annotated[float, Field(ge=0.1, le=30.0)] = 1.0
    #: a vehicle whose state goes stale: commanded to land, or to hold (PX4 AUTO.LOITER);
    #: one that leaves the arena always lands
    lost_action: Literal["land", "hold"] = "land"
    ready_timeout_s: Annotated[float, Field(gt=0.0, le=300.0)] = 30.0
    signing_key_hex: str | None = None
    allow_remote: bool = False
    #: [[x, y, z] min, [x, y, z] max] of the flight volume (ENU, m): the leaders' script
    #: must stay inside; a vehicle outside by more than ``arena_margin_m`` is landed.
    arena: list[list[float]] | None = None
    arena_margin_m: Annotated[float, Field(ge=0.0, le=10.0)] = 0.5
    vehicle: list[VehicleLink]


def parse_vehicles(text: str, n_followers: int, source: str = "vehicles") -> VehiclesConfig:
    """Validate VEHICLES.toml against a scenario of ``n_followers`` followers.

    Raises
    ------
    ScenarioError
        One ``(key, reason)`` per problem.
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError([("(file)", f"not valid TOML: {exc}")], source) from None
    try:
        cfg = VehiclesConfig.model_validate(data)
    except ValidationError as exc:
        raise ScenarioError(pydantic_problems(exc, VehiclesConfig), source) from None
    problems: list[tuple[str, str]] = []
    followers = [v.follower for v in cfg.vehicle]
    for k, link in enumerate(cfg.vehicle):
        key = f"vehicle[{k}]"
        if link.follower > n_followers:
            problems.append(
                (f"{key}.follower", f"= {link.follower}, the scenario has {n_followers} followers")
            )
        match = _ENDPOINT.match(link.endpoint)
        if match is None:
            problems.append(
                (f"{key}.endpoint", "expected udpin:HOST:PORT, udpout:HOST:PORT or tcp:HOST:PORT")
            )
        else:
            host, port = match.group(2), int(match.group(3))
            if not 1 <= port <= 65535:
                problems.append((f"{key}.endpoint", f"port {port} out of range"))
            if host not in _LOOPBACK and not cfg.allow_remote:
                reason = f"host {host} is not loopback: set allow_remote = true for a network"
                problems.append((f"{key}.endpoint", reason))
        if link.peer is not None:
            match = _PEER.match(link.peer)
            if match is None:
                problems.append((f"{key}.peer", "expected HOST:PORT (IPv4 or localhost)"))
            elif not 1 <= int(match.group(2)) <= 65535:
                problems.append((f"{key}.peer", f"port {match.group(2)} out of range"))
            elif match.group(1) not in _LOOPBACK and not cfg.allow_remote:
                reason = f"host {match.group(1)} is not loopback: set allow_remote = true"
                problems.append((f"{key}.peer", reason))
    peers = [v.peer for v in cfg.vehicle if v.peer is not None]
    for address in sorted({a for a in peers if peers.count(a) > 1}):
        problems.append(("vehicle", f"peer address {address} is used twice"))
    missing = sorted(set(range(1, n_followers + 1)) - set(followers))
    if missing:
        problems.append(("vehicle", f"no vehicle for followers {missing}"))
    for f in sorted({f for f in followers if followers.count(f) > 1}):
        problems.append(("vehicle", f"follower {f} has more than one vehicle"))
    ids = [v.system_id for v in cfg.vehicle]
    for s in sorted({s for s in ids if ids.count(s) > 1}):
        problems.append(("vehicle", f"system_id {s} is used twice"))
    if cfg.gcs_system_id in ids:
        problems.append(("gcs_system_id", f"= {cfg.gcs_system_id} is also a vehicle's system_id"))
    if cfg.signing_key_hex is not None:
        if not re.fullmatch(r"[0-9a-fA-F]{64}", cfg.signing_key_hex):
            problems.append(("signing_key_hex", "must be 64 hex digits (a 32-byte key)"))
    if cfg.arena is not None:
        shape_ok = len(cfg.arena) == 2 and all(len(c) == 3 for c in cfg.arena)
        if not shape_ok or any(lo >= hi for lo, hi in zip(*cfg.arena, strict=False)):
            problems.append(
                ("arena", "expected [[xmin, ymin, zmin], [xmax, ymax, zmax]], min < max")
            )
    if problems:
        raise ScenarioError(problems, source)
    cfg.vehicle.sort(key=lambda v: v.follower)
    return cfg


def load_vehicles(path: str | Path, n_followers: int) -> VehiclesConfig:
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError([("(file)", f"cannot read: {exc}")], str(path)) from None
    return parse_vehicles(text, n_followers, str(path))


def demo_vehicles(
    ports: list[int],
    setpoint: str = "attitude",
    signing_key_hex=None,
    peer_ports=None,
    lost_action: str = "land",
) -> str:
    """VEHICLES.toml text for simulated vehicles on the given loopback ports, follower i
    on ``ports[i - 1]`` (and its own process hearing its peers on ``peer_ports[i - 1]``)."""
    lines = ["rate_hz = 100", f'setpoint = "{setpoint}"', f'lost_action = "{lost_action}"']
    if signing_key_hex:
        lines.append(f'signing_key_hex = "{signing_key_hex}"')
    lines.append("")
    for i, port in enumerate(ports):
        lines += [
            "[[vehicle]]",
            f"follower = {i + 1}",
            f'endpoint = "udpout:127.0.0.1:{port}"',
            f"system_id = {i + 1}",
            "hover_thrust = 0.5",
        ]
        if peer_ports is not None:
            lines.append(f'peer = "127.0.0.1:{peer_ports[i]}"')
        lines.append("")
    return "\n".join(lines)
