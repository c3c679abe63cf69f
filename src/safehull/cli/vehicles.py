"""The vehicles' side of a flight: mocap (poses to the vehicles) and vehicle-sim (a
simulated PX4 vehicle)."""

from __future__ import annotations

import contextlib
import signal
import sys
from pathlib import Path

from safehull._textio import strict_json
from safehull.cli.common import (
    EXIT_DIVERGED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_TERMINATED,
    UsageError,
    compile_notice,
    parse_overrides,
    require_station,
)


def cmd_mocap(args) -> int:
    require_station()
    from safehull.station.mocap import FileReplay, ResultReplay, forward
    from safehull.station.vehicles import load_vehicles

    if not 1.0 <= args.rate_hz <= 1000.0:
        raise UsageError("--rate-hz must be in [1, 1000]")
    if args.demo:
        return mocap_demo_command(args)
    if args.source is None or args.vehicles is None:
        raise UsageError("give SOURCE and --vehicles VEHICLES.toml, or --demo")
    source_path = Path(args.source)
    if source_path.is_dir():
        from safehull.results.result import load_result

        result = load_result(source_path)
        source = ResultReplay.from_result(result)
        n = result["x"].shape[1]
    else:
        source = FileReplay.from_csv(source_path)
        n = max(source.series)
    vehicles = load_vehicles(args.vehicles, n)
    stop: list[int] = []

    def on_signal(signum, _frame):
        stop.append(signum)

    previous = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(ValueError):
            previous[sig] = signal.signal(sig, on_signal)
    try:
        sent = forward(source, vehicles, args.message, args.rate_hz, args.duration,
                       should_stop=lambda: bool(stop))  # fmt: skip
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if args.json:
        sys.stdout.write(strict_json({"sent": {str(k): v for k, v in sent.items()}}) + "\n")
    else:
        print("poses sent: " + ", ".join(f"follower {f}: {c}" for f, c in sorted(sent.items())))
    if stop:
        return EXIT_TERMINATED if stop[0] == signal.SIGTERM else EXIT_INTERRUPTED
    return EXIT_OK


def mocap_demo_command(args) -> int:
    from safehull.scenario.build import load_scenario
    from safehull.station.run import mocap_demo

    scenario = load_scenario(args.scenario, parse_overrides(args.set))
    if scenario.vehicle is None:
        raise UsageError("--demo replays to simulated rigid-body vehicles: use e.g. 'experiment'")
    rows = mocap_demo(scenario, args.scenario, args.set, args.message, args.rate_hz, args.duration)
    ok = all(
        r["received"] == r["sent"] > 0
        and r["max_position_error_m"] < 1e-5
        and r["max_attitude_error"] < 1e-5
        for r in rows.values()
    )
    if args.json:
        sys.stdout.write(strict_json({"ok": ok, "followers": rows}, indent=2) + "\n")
    else:
        print(f"{scenario.name}: the simulator's run replayed as motion capture "
              f"({args.message}) to {len(rows)} simulated vehicles")  # fmt: skip
        for f, r in rows.items():
            err = (f", max error {r['max_position_error_m']:.1e} m, attitude "
                   f"{r['max_attitude_error']:.1e}" if r["received"] else "")  # fmt: skip
            print(f"  follower {f}: sent {r['sent']}, received {r['received']}{err}")
        print("  every pose arrived as sent" if ok else "  MISMATCH: see above")
    return EXIT_OK if ok else EXIT_DIVERGED


def cmd_vehicle_sim(args) -> int:
    from safehull.scenario.build import load_scenario

    require_station()
    from safehull.station.run import run_vehicle_sim
    from safehull.station.vehicle_sim import Px4Params

    scenario = load_scenario(args.scenario, parse_overrides(args.set))
    if scenario.vehicle is None:
        raise UsageError(
            "vehicle-sim flies the rigid body: use a scenario with plant = "
            "'rigid_body' (e.g. 'experiment')"
        )
    if not 1 <= args.follower <= scenario.n_followers:
        raise UsageError(f"--follower must be 1..{scenario.n_followers}")
    if not 0.0 <= args.loss < 1.0:
        raise UsageError("--loss must be in [0, 1)")
    if args.state_rate_hz is not None and not 20.0 <= args.state_rate_hz <= 1000.0:
        raise UsageError("--state-rate-hz must be in [20, 1000]")
    if not 0.1 <= args.offboard_loss_s <= 60.0:
        raise UsageError("--offboard-loss-s must be in [0.1, 60] (PX4's COM_OF_LOSS_T)")
    if args.remote_port is not None and not 1 <= args.remote_port <= 65535:
        raise UsageError("--remote-port must be 1..65535")
    if args.host not in ("127.0.0.1", "localhost") and not args.allow_remote:
        raise UsageError(f"--host {args.host} is not loopback: add --allow-remote")
    compile_notice(["vehicle"])
    run_vehicle_sim(
        scenario,
        args.follower,
        args.port,
        args.host,
        args.system_id,
        args.delay_ms / 1e3,
        args.jitter_ms / 1e3,
        args.loss,
        args.kill_link_at,
        args.duration,
        start_on_ground=args.start_on_ground,
        signing_key_hex=args.signing_key_hex,
        state_rate_hz=args.state_rate_hz,
        state_messages=args.state_messages,
        vision_log=args.vision_log,
        kill_state_at_s=args.kill_state_at,
        streams=args.streams,
        remote_port=args.remote_port,
        px4=Px4Params(
            args.offboard_loss_s,
            args.offboard_loss_action,
            args.disarm_land_s,
            args.disarm_preflight_s,
        ),
        max_setpoint_age_s=None if args.max_setpoint_age_ms < 0 else args.max_setpoint_age_ms / 1e3,
    )
    return EXIT_OK


def add_vehicle_commands(sub) -> None:
    """The sub-commands ``mocap`` and ``vehicle-sim``."""
    mo = sub.add_parser("mocap", help="send each vehicle its motion-capture pose (EKF2)")
    mo.add_argument("source", nargs="?",
                    help="a pose CSV (t,follower,x,y,z,qw,qx,qy,qz) or a run folder")  # fmt: skip
    mo.add_argument("--vehicles", help="VEHICLES.toml")
    mo.add_argument(
        "--demo",
        action="store_true",
        help="replay the simulator's run of --scenario to simulated vehicles",
    )
    mo.add_argument("--scenario", default="experiment", help="--demo: its scenario")
    mo.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a scenario key, e.g. time.horizon_s=20")  # fmt: skip
    mo.add_argument("--message", choices=["vision", "odometry"], default="vision",
                    help="VISION_POSITION_ESTIMATE or ODOMETRY")  # fmt: skip
    mo.add_argument("--rate-hz", type=float, default=100.0, help="poses per second, 1-1000")
    mo.add_argument("--duration", type=float, help="s (default: the source's length)")
    mo.add_argument("--json", action="store_true", help="print the summary as JSON")
    mo.set_defaults(func=cmd_mocap)

    vs = sub.add_parser("vehicle-sim", help="a simulated PX4 vehicle on UDP (rigid body)")
    vs.add_argument("scenario", help="its vehicle model and start come from this scenario")
    vs.add_argument("--follower", type=int, required=True, help="1-based")
    vs.add_argument("--port", type=int, required=True, help="UDP port it listens on")
    vs.add_argument("--host", default="127.0.0.1", help="address it listens on (loopback)")
    vs.add_argument("--allow-remote", action="store_true", help="allow a --host not on loopback")
    vs.add_argument("--system-id", type=int, help="MAVLink system id (default the follower's)")
    vs.add_argument("--delay-ms", type=float, default=0.0, help="emulated link delay, ms")
    vs.add_argument("--jitter-ms", type=float, default=0.0, help="emulated delay jitter, ms")
    vs.add_argument("--loss", type=float, default=0.0, help="fraction of messages lost")
    vs.add_argument("--kill-link-at", type=float, metavar="T",
                    help="cut the link T s after entering offboard")  # fmt: skip
    vs.add_argument("--duration", type=float, default=float("inf"), help="s")
    vs.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a scenario key, e.g. time.horizon_s=20")  # fmt: skip
    vs.add_argument("--start-on-ground", action="store_true",
                    help="start landed and disarmed below the scenario's start")  # fmt: skip
    vs.add_argument("--signing-key-hex", help="64 hex digits: accept and send only signed")
    vs.add_argument("--state-rate-hz", type=float,
                    help="state messages, 20-1000 Hz (default: PX4's, 30 and 50)")  # fmt: skip
    vs.add_argument("--state-messages", choices=["local_position", "odometry"],
                    default="local_position",
                    help="LOCAL_POSITION_NED + ATTITUDE_QUATERNION, or ODOMETRY")  # fmt: skip
    vs.add_argument("--streams", choices=["px4", "state"], default="px4",
                    help="PX4's onboard-mode streams, or the state messages alone")  # fmt: skip
    vs.add_argument("--remote-port", type=int,
                    help="send there before anyone has spoken (PX4's mavlink -o)")  # fmt: skip
    vs.add_argument("--offboard-loss-s", type=float, default=1.0, help="COM_OF_LOSS_T, s")
    vs.add_argument("--offboard-loss-action", choices=["land", "hold"], default="land",
                    help="COM_OBL_RC_ACT")  # fmt: skip
    vs.add_argument("--disarm-land-s", type=float, default=2.0, help="COM_DISARM_LAND (<0 never)")
    vs.add_argument("--max-setpoint-age-ms", type=float, default=100.0,
                    help="refuse setpoints older at arrival (< 0: never)")  # fmt: skip
    vs.add_argument("--disarm-preflight-s", type=float, default=10.0,
                    help="COM_DISARM_PRFLT, s (<0 never)")  # fmt: skip
    vs.add_argument("--vision-log", help="write the mocap poses it receives here (.npz)")
    vs.add_argument("--kill-state-at", type=float, metavar="T",
                    help="stop its state stream T s after entering offboard")  # fmt: skip
    vs.set_defaults(func=cmd_vehicle_sim)
