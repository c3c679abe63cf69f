"""What ``safehull fly`` and ``safehull vehicle-sim`` run: a flight with its record, and
simulated vehicles on loopback for ``--demo``."""

from __future__ import annotations

import contextlib
import secrets
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from safehull._textio import strict_json
from safehull.station.launch import (
    free_udp_ports,
    proc_tail,
    relay_events,
    start_simulated_vehicles,
    stop,
)
from safehull.station.vehicles import demo_vehicles, load_vehicles, parse_vehicles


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
    per_vehicle: bool = False,
    peer_faults: tuple[float, float, float] = (0.0, 0.0, 0.0),
    kill_follower_at: dict[int, float] | None = None,
    vehicle_args: list[str] = (),
    kill_state: dict[int, float] | None = None,
    lost_action: str = "land",
    station_settings: dict | None = None,
    on_tick=None,
) -> dict:
    """Fly ``scenario`` (with its vehicles, or simulated ones on loopback with ``demo``)
    and write the record to ``out``; returns the flight summary.

    ``per_vehicle``: each follower's law runs in its own ``safehull follower`` process
    (hearing the others over the peer link, ``peer_faults`` = (delay, jitter, loss) on
    what each sends); ``kill_follower_at`` {follower: T} kills that process T s into its
    flight (its vehicle's own failsafe then lands it). ``vehicle_args``: more arguments of
    every ``--demo`` vehicle (``safehull vehicle-sim``); ``kill_state`` {follower: T}: that
    vehicle stops streaming its state at T s (its link stays up); ``lost_action`` and
    ``station_settings`` (more top-level keys, e.g. ``{"realtime_priority": 50}``): of the
    demo's VEHICLES.toml. ``on_tick``: the central station's per-tick observer
    (:class:`~safehull.station.station.GroundStation`)."""
    from safehull.station.station import GroundStation

    procs: list[subprocess.Popen] = []
    if demo:
        ports = free_udp_ports(scenario.n_followers)
        key = secrets.token_hex(32) if signing else None
        peer_ports = free_udp_ports(scenario.n_followers) if per_vehicle else None
        text = demo_vehicles(ports, setpoint, key, peer_ports, lost_action)
        if station_settings:
            import tomli_w

            text = tomli_w.dumps(station_settings) + text
        each = [
            ["--kill-state-at", str(kill_state[i + 1])] if kill_state and i + 1 in kill_state
            else [] for i in range(scenario.n_followers)
        ]  # fmt: skip
        extra = (
            (["--start-on-ground"] if start_on_ground else [])
            + (["--signing-key-hex", key] if key else [])
            + list(vehicle_args)
        )
        vehicles = parse_vehicles(text, scenario.n_followers, "demo vehicles")
    else:
        vehicles = load_vehicles(vehicles_path, scenario.n_followers)  # checked, then copied
        text = Path(vehicles_path).read_text(encoding="utf-8")
    if per_vehicle:
        # compile the per-follower tick here, once, before the processes load it
        warm = GroundStation(scenario, vehicles, own=[0], clock=time.monotonic)
        try:
            warm.warm_up()
        finally:
            warm.close()
        try:
            if demo:
                procs = start_simulated_vehicles(
                    scenario_arg, overrides, ports, kill_link, extra=extra, each=each
                )
            flight = fly_followers(
                scenario, scenario_arg, overrides, text, vehicles, on_event, peer_faults,
                kill_follower_at or {},
            )  # fmt: skip
        finally:
            stop(procs)
    else:
        station = GroundStation(scenario, vehicles, on_event=on_event, on_tick=on_tick)
        try:
            station.warm_up()  # compile before any vehicle is armed
            if demo:
                procs = start_simulated_vehicles(
                    scenario_arg, overrides, ports, kill_link, extra=extra, each=each
                )
            station.fly()
        finally:
            station.close()
            stop(procs)
        flight = station.record()
    # The vehicles are down: the simulator's run of the same scenario, for the record
    # (how far the flight went from it); a flight that never ticked has nothing to compare.
    reference, reference_error = None, None
    if len(flight.log.t) > 0:
        from safehull.run import simulate

        try:
            reference = simulate(scenario, threads=1)  # the loop `safehull warmup` compiled
        except Exception as exc:  # the flight's own record is written all the same
            reference_error = f"{type(exc).__name__}: {exc}"
    from safehull.station.record import flight_result

    result = flight_result(flight, reference)
    if reference_error is not None:
        result.metrics["reference_error"] = reference_error
    if vehicles.signing_key_hex:  # the record does not keep the key
        text = text.replace(vehicles.signing_key_hex, "<key>")

    def extra_files(_result, folder: Path) -> None:
        (folder / "vehicles.toml").write_text(text)
        (folder / "flight.json").write_text(strict_json(result.metrics, indent=1) + "\n")

    result.save(out, replace=True, writers=(extra_files,))
    return result.metrics


def fly_followers(
    scenario, scenario_arg, overrides, vehicles_text, vehicles, on_event, peer_faults,
    kill_at,
):  # fmt: skip
    """One ``safehull follower`` process per follower, on this machine; waits for them all
    (an operator's Ctrl-C or SIGTERM is passed on: each lands its vehicle) and merges
    their logs (:func:`~safehull.station.record.merge_follower_logs`)."""
    from safehull.station.record import load_follower_log, merge_follower_logs

    n = scenario.n_followers
    cfg = vehicles
    limit = (
        cfg.heartbeat_timeout_s + cfg.prestream_s + 2 * cfg.command_retries * cfg.ack_timeout_s
        + cfg.takeoff_timeout_s + cfg.ready_timeout_s + cfg.start_lead_s
        + scenario.horizon + cfg.land_timeout_s + 30.0
    )  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="safehull-followers-") as folder:
        folder = Path(folder)
        path = folder / "vehicles.toml"
        path.write_text(vehicles_text)
        procs, readers = [], []
        delay, jitter, loss = peer_faults
        for i in range(n):
            cmd = [sys.executable, "-m", "safehull", "follower", scenario_arg, "--vehicles",
                   str(path), "--id", str(i + 1), "--log-out", str(folder / f"f{i + 1}.npz"),
                   "--peer-delay-ms", str(delay * 1e3), "--peer-jitter-ms", str(jitter * 1e3),
                   "--peer-loss", str(loss)]  # fmt: skip
            for item in overrides:
                cmd += ["--set", item]
            proc = subprocess.Popen(
                cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, bufsize=1
            )
            proc.tail, proc.started, proc.follower = [], None, i + 1
            procs.append(proc)
            reader = threading.Thread(target=relay_events, args=(proc, on_event), daemon=True)
            reader.start()
            readers.append(reader)
        handlers = {}

        def forward(signum, _frame):
            for p in procs:
                if p.poll() is None:
                    p.send_signal(signum)

        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(ValueError):  # not the main thread
                handlers[sig] = signal.signal(sig, forward)
        began = time.monotonic()
        killed = set()
        try:
            while any(p.poll() is None for p in procs):
                elapsed = time.monotonic() - began
                for f, at in kill_at.items():
                    p = procs[f - 1]
                    due = p.started is not None and time.monotonic() - p.started >= at
                    if f not in killed and due and p.poll() is None:
                        p.kill()
                        killed.add(f)
                if elapsed > limit:
                    forward(signal.SIGTERM, None)
                    break
                time.sleep(0.05)
            for p in procs:
                try:
                    p.wait(timeout=cfg.land_timeout_s + 10.0)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        finally:
            for sig, handler in handlers.items():
                signal.signal(sig, handler)
            for p in procs:
                if p.poll() is None:
                    p.kill()
        for reader in readers:
            reader.join(timeout=5)
        logs, failures = {}, {}
        for i, p in enumerate(procs):
            log = folder / f"f{i + 1}.npz"
            if log.exists():
                logs[i] = load_follower_log(log)
            else:
                why = "killed" if (i + 1) in killed else f"exited with {p.returncode}"
                failures[i] = f"{why}, no log" + (
                    f" (last: {proc_tail(p)})" if p.tail and (i + 1) not in killed else ""
                )
        return merge_follower_logs(scenario, cfg, logs, failures)


def run_follower(scenario, vehicles_path, follower, log_out, peer_faults, on_event=None) -> dict:
    """Follower ``follower`` (1-based) alone: its vehicle, its law, its peers; the flight's
    log to ``log_out``; returns its own summary."""
    from safehull.station.faults import LinkFaults
    from safehull.station.record import save_follower_log
    from safehull.station.station import GroundStation

    vehicles = load_vehicles(vehicles_path, scenario.n_followers)
    delay, jitter, loss = peer_faults
    if on_event is not None:  # this process's own events are its follower's
        report = on_event

        def on_event(t, who, text):
            report(t, follower if who is None else who, text)

    station = GroundStation(
        scenario, vehicles, own=[follower - 1], on_event=on_event,
        peer_faults=LinkFaults(delay, jitter, loss, seed=follower),
    )  # fmt: skip
    try:
        station.warm_up()
        station.fly()
    finally:
        station.close()
    if log_out is not None:
        peer_link = station.peers.link if station.peers is not None else None
        save_follower_log(station.record(), follower - 1, station.t0, peer_link, log_out)
    return {"status": "aborted" if station.abort_reason else "ok", "signal": station.signal,
            "abort_reason": station.abort_reason}  # fmt: skip


def mocap_demo(scenario, scenario_arg, overrides, message="vision", rate_hz=100.0,
               duration_s: float | None = None) -> dict:  # fmt: skip
    """``safehull mocap --demo``: the simulator's run of ``scenario`` replayed as motion
    capture to one simulated vehicle per follower on loopback (for ``duration_s`` at most);
    each vehicle keeps what it receives, which is compared with the run. Returns, per
    follower, poses sent, received and the largest position (m) and attitude (Frobenius)
    difference."""
    import numpy as np

    from safehull.run import simulate
    from safehull.station.mocap import ResultReplay, forward

    run = simulate(scenario, threads=1)
    source = ResultReplay.from_result(run, scenario.yaw)
    n = scenario.n_followers
    ports = free_udp_ports(n)
    vehicles = parse_vehicles(demo_vehicles(ports), n, "demo vehicles")
    with tempfile.TemporaryDirectory(prefix="safehull-mocap-") as folder:
        logs = [Path(folder) / f"v{i + 1}.npz" for i in range(n)]
        procs = []
        try:
            procs = start_simulated_vehicles(
                scenario_arg, overrides, ports, each=[["--vision-log", str(p)] for p in logs]
            )
            sent = forward(source, vehicles, message, rate_hz, duration_s)
            time.sleep(0.2)
        finally:
            stop(procs)
        out = {}
        t, x, R = run["t"], run["x"], source.series
        for i in range(n):
            got = np.load(logs[i]) if logs[i].exists() else None
            received = 0 if got is None else len(got["t"])
            row = {"sent": sent[i + 1], "received": received}
            if received:
                k = np.searchsorted(t, got["t"] - 5e-6)
                row["max_position_error_m"] = float(np.abs(got["x"] - x[k, i]).max())
                row["max_attitude_error"] = float(np.abs(got["R"] - R[i + 1][2][k]).max())
            out[i + 1] = row
        return out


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
    state_rate_hz: float | None = None,
    state_messages: str = "local_position",
    vision_log: str | None = None,
    kill_state_at_s: float | None = None,
    streams: str = "px4",
    remote_port: int | None = None,
    px4=None,
    max_setpoint_age_s: float | None = 0.1,
) -> None:
    """One simulated vehicle for follower ``follower`` (1-based) of ``scenario``; with
    ``vision_log``, the motion-capture poses it received are written there (.npz: t, x,
    R, ENU / FLU) when it stops. ``px4``: its Px4Params (None: PX4's defaults)."""
    import numpy as np

    from safehull.station.faults import LinkFaults
    from safehull.station.vehicle_model import fly_steps
    from safehull.station.vehicle_sim import SimulatedVehicle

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
        state_rate_hz=state_rate_hz,
        state_messages=state_messages,
        kill_state_at_s=kill_state_at_s,
        streams=streams,
        remote_port=remote_port,
        px4=px4,
        max_setpoint_age_s=max_setpoint_age_s,
    )
    v = vehicle  # load the compiled model before saying ready
    fly_steps(0, 0.001, 1, v.body, v.R_d, v.thrust, v.vp, v.gravity, v.drag, v.work)
    from safehull.control.attitude import collective_thrust, desired_attitude

    u = np.array([0.0, 0.0, scenario.gravity])
    desired_attitude(u, v.vp.mass, 0.0, v.vp.tilt_max, np.eye(3))
    collective_thrust(u, v.vp.mass, np.eye(3), v.vp.thrust_min, v.vp.thrust_max)
    print("ready", flush=True)
    try:
        vehicle.run(duration_s)
    finally:
        vehicle.close()
        if vision_log is not None:
            import io

            from safehull.atomic import write_bytes_atomic

            poses = vehicle.vision
            buffer = io.BytesIO()
            np.savez(
                buffer,
                t=np.array([p[0] for p in poses], float),
                x=np.array([p[1] for p in poses], float).reshape(-1, 3),
                R=np.array([p[2] for p in poses], float).reshape(-1, 3, 3),
            )
            write_bytes_atomic(Path(vision_log), buffer.getvalue())
