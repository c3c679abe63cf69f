"""What ``safehull fly`` and ``safehull vehicle-sim`` run: a flight with its record, and
simulated vehicles on loopback for ``--demo``."""

from __future__ import annotations

import contextlib
import os
import secrets
import socket
import subprocess
import sys
import time
from pathlib import Path

from .._textio import strict_json
from .vehicles import demo_vehicles, load_vehicles, parse_vehicles


def free_udp_ports(count: int) -> list[int]:
    """Loopback UDP ports free right now (the OS picks them)."""
    sockets, ports = [], []
    for _ in range(count):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        sockets.append(s)
        ports.append(s.getsockname()[1])
    for s in sockets:
        s.close()
    return ports


def start_simulated_vehicles(
    scenario_arg: str,
    overrides: list[str],
    ports: list[int],
    kill_link: dict[int, float] | None = None,
    duration_s: float = 600.0,
    extra: list[str] = (),
) -> list[subprocess.Popen]:
    """One ``safehull vehicle-sim`` process per follower, listening on ``ports``; returns
    once each has said it is ready (its compiled model loaded)."""
    procs = []
    for i, port in enumerate(ports):
        cmd = [
            sys.executable,
            "-m",
            "safehull",
            "vehicle-sim",
            scenario_arg,
            "--follower",
            str(i + 1),
            "--port",
            str(port),
            "--duration",
            str(duration_s),
        ]
        for item in overrides:
            cmd += ["--set", item]
        cmd += list(extra)
        if kill_link and (i + 1) in kill_link:
            cmd += ["--kill-link-at", str(kill_link[i + 1])]
        procs.append(
            subprocess.Popen(
                cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ)
            )
        )
    deadline = time.monotonic() + 120.0
    for i, proc in enumerate(procs):
        line = proc.stdout.readline() if time.monotonic() < deadline else ""
        if "ready" not in line:
            for p in procs:
                p.kill()
            err = proc.stderr.read()[-500:] if proc.poll() is not None else ""
            raise RuntimeError(f"simulated vehicle {i + 1} did not start: {line.strip()} {err}")
    return procs


def stop(procs: list[subprocess.Popen]) -> None:
    for proc in procs:
        if proc.poll() is None:
            proc.terminate()
    for proc in procs:
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()


def fly(
    scenario,
    scenario_arg: str,
    overrides: list[str],
    vehicles_path: str | None,
    demo: bool,
    out: Path,
    kill_link: dict[int, float] | None = None,
    setpoint: str = "attitude",
    start_on_ground: bool = False,
    signing: bool = False,
    on_event=None,
) -> dict:
    """Fly ``scenario`` (with its vehicles, or simulated ones on loopback with ``demo``)
    and write the record to ``out``; returns the flight summary."""
    from .station import GroundStation

    procs: list[subprocess.Popen] = []
    if demo:
        ports = free_udp_ports(scenario.n_followers)
        key = secrets.token_hex(32) if signing else None
        text = demo_vehicles(ports, setpoint, key)
        extra = (["--start-on-ground"] if start_on_ground else []) + (
            ["--signing-key-hex", key] if key else []
        )
        vehicles = parse_vehicles(text, scenario.n_followers, "demo vehicles")
    else:
        text = Path(vehicles_path).read_text(encoding="utf-8")
        vehicles = load_vehicles(vehicles_path, scenario.n_followers)
    station = GroundStation(scenario, vehicles, on_event=on_event)
    try:
        station.warm_up()  # compile before any vehicle is armed
        if demo:
            procs = start_simulated_vehicles(scenario_arg, overrides, ports, kill_link, extra=extra)
        station.fly()
    finally:
        station.close()
        stop(procs)
    # The vehicles are down: the simulator's run of the same scenario, for the record.
    reference = None
    with contextlib.suppress(Exception):
        from ..results import simulate

        reference = simulate(scenario)
    result = station.result(reference)
    if vehicles.signing_key_hex:  # the record does not keep the key
        text = text.replace(vehicles.signing_key_hex, "<key>")

    def extra_files(_result, folder: Path) -> None:
        (folder / "vehicles.toml").write_text(text)
        (folder / "flight.json").write_text(strict_json(result.metrics, indent=1) + "\n")

    result.save(out, replace=True, writers=(extra_files,))
    return result.metrics


def run_vehicle_sim(
    scenario,
    follower: int,
    port: int,
    host: str = "127.0.0.1",
    system_id: int | None = None,
    delay_s: float = 0.0,
    jitter_s: float = 0.0,
    loss: float = 0.0,
    kill_link_at_s: float | None = None,
    duration_s: float = float("inf"),
    hover_thrust: float = 0.5,
    start_on_ground: bool = False,
    signing_key_hex: str | None = None,
) -> None:
    """One simulated vehicle for follower ``follower`` (1-based) of ``scenario``."""
    import numpy as np

    from .vehicle_sim import LinkFaults, SimulatedVehicle, fly_steps

    i = follower - 1
    start = np.array(scenario.initial_position[i], float)
    if start_on_ground:
        start[2] = 0.0
    vehicle = SimulatedVehicle(
        f"udpin:{host}:{port}",
        system_id or follower,
        scenario.vehicle,
        start,
        drag=scenario.drag[i],
        gravity=scenario.gravity,
        yaw=scenario.yaw,
        hover_thrust=hover_thrust,
        faults=LinkFaults(delay_s, jitter_s, loss, kill_link_at_s, seed=follower),
        attitude_every=scenario.attitude_every,
        signing_key=bytes.fromhex(signing_key_hex) if signing_key_hex else None,
    )
    v = vehicle  # load the compiled model before saying ready
    fly_steps(
        0,
        0.001,
        1,
        v.x,
        v.v,
        v.R,
        v.omega,
        v.rotors,
        v.rotor_cmd,
        v.R_d,
        v.thrust,
        v.vp,
        v.gravity,
        v.drag,
        np.zeros(3),
        v.scratch,
        v.e_R,
    )
    from ..control.attitude import collective_thrust, desired_attitude

    u = np.array([0.0, 0.0, scenario.gravity])
    desired_attitude(u, v.vp.mass, 0.0, v.vp.tilt_max, np.eye(3))
    collective_thrust(u, v.vp.mass, np.eye(3), v.vp.thrust_min, v.vp.thrust_max)
    print("ready", flush=True)
    try:
        vehicle.run(duration_s)
    finally:
        vehicle.close()
