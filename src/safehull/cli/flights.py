"""The commands that fly: fly (the ground station, real or simulated vehicles) and follower
(one follower's law as its own process); the vehicles' side is :mod:`safehull.cli.vehicles`."""

from __future__ import annotations

import signal
import sys
from datetime import datetime
from pathlib import Path

from safehull._textio import strict_json
from safehull.cli.common import (
    EXIT_DIVERGED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_TERMINATED,
    EXIT_UNSAFE,
    UsageError,
    add_peer_faults,
    compile_notice,
    fmt,
    infeasible_rows,
    parse_overrides,
    peer_fault_options,
    print_event,
    print_table,
    require_station,
)
from safehull.cli.foxglove import add_live_option, flight_view
from safehull.metrics.safety import describe_loss
from safehull.output import (
    prepare_output,
    safe_run_name,
)


def flight_exit(summary: dict) -> int:
    """The exit status of a flight: a lost margin is an error unless the scenario accepts
    it (status "unsafe"), an abort is 3."""
    for loss in summary.get("safety_lost") or []:
        sys.stderr.write(f"{'warning' if summary.get('unsafe_allowed') else 'error'}: "
                         f"{describe_loss(loss)}\n")  # fmt: skip
    if summary["status"] == "unsafe":
        return EXIT_OK if summary.get("unsafe_allowed") else EXIT_UNSAFE
    return EXIT_OK if summary["status"] == "ok" else EXIT_DIVERGED


def cmd_fly(args) -> int:
    from safehull.scenario.build import load_scenario

    require_station()
    from safehull.station.failsafes import StationError
    from safehull.station.run import fly

    scenario = load_scenario(args.scenario, parse_overrides(args.set))
    if scenario.safety_enabled and scenario.safety_method == "centralized":
        raise UsageError("safety.method = centralized runs in the simulator only (the "
                         "station runs each follower's own filter): use another one")  # fmt: skip
    if args.demo and scenario.vehicle is None:
        raise UsageError(
            "--demo flies simulated rigid-body vehicles: the scenario needs plant = "
            "'rigid_body' (e.g. 'experiment')"
        )
    if not args.demo and not args.vehicles:
        raise UsageError("give --vehicles VEHICLES.toml, or --demo for simulated vehicles")
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    name = f"fly-{safe_run_name(scenario.name)}-{stamp}"
    out = Path(args.out) if args.out else Path("runs") / name
    kill = kill_process = kill_state = None
    if any(a is not None for a in (args.kill_link_at, args.kill_process_at, args.kill_state_at)):
        if not 1 <= args.kill_follower <= scenario.n_followers:
            raise UsageError(f"--kill-follower must be 1..{scenario.n_followers}")
    if args.kill_link_at is not None:
        kill = {args.kill_follower: args.kill_link_at}
    if args.kill_state_at is not None:
        kill_state = {args.kill_follower: args.kill_state_at}
    if args.kill_process_at is not None:
        if not args.per_vehicle:
            raise UsageError("--kill-process-at needs --per-vehicle")
        kill_process = {args.kill_follower: args.kill_process_at}
    demo_only = args.start_on_ground or args.signing or args.kill_link_at is not None
    demo_only = demo_only or args.kill_state_at is not None or args.lost_action != "land"
    demo_only = demo_only or args.state_messages != "local_position" or args.state_rate_hz != 50
    demo_only = demo_only or args.vehicle_streams != "px4"
    if demo_only and not args.demo:
        raise UsageError("--start-on-ground, --signing, --kill-link-at, --kill-state-at, "
                         "--lost-action, --state-messages, --state-rate-hz and "
                         "--vehicle-streams are for --demo "
                         "(with --vehicles, lost_action is in VEHICLES.toml)")  # fmt: skip
    if not 20.0 <= args.state_rate_hz <= 1000.0:
        raise UsageError("--state-rate-hz must be in [20, 1000]")
    peer_faults = peer_fault_options(args)
    if any(peer_faults) and not args.per_vehicle:
        raise UsageError("--peer-delay-ms, --peer-jitter-ms and --peer-loss need --per-vehicle")
    if args.foxglove is not None and args.per_vehicle:
        raise UsageError("--foxglove shows the central station's ticks: not with --per-vehicle")
    compile_notice(["law", *(["vehicle"] if args.demo else []), "simulator"], args.quiet)
    lock = prepare_output(out, args.force)
    view = publisher = None
    try:
        if args.foxglove is not None:
            view, publisher = flight_view(scenario, args.foxglove)
        summary = fly(
            scenario, args.scenario, args.set, args.vehicles, args.demo, out, kill,
            args.setpoint, args.start_on_ground, args.signing,
            on_event=None if args.quiet else print_event, per_vehicle=args.per_vehicle,
            peer_faults=peer_faults, kill_follower_at=kill_process,
            vehicle_args=["--state-messages", args.state_messages, "--state-rate-hz",
                          str(args.state_rate_hz), "--streams", args.vehicle_streams],
            kill_state=kill_state,
            lost_action=args.lost_action, on_tick=publisher,
        )  # fmt: skip
    except StationError as exc:
        raise UsageError(str(exc)) from None
    finally:
        lock.release()
        if view is not None:
            view.close()
    if args.json:
        sys.stdout.write(strict_json({"out": str(out), "flight": summary}, indent=2) + "\n")
    else:
        how = "per-vehicle follower processes" if args.per_vehicle else "the ground station"
        print(f"{scenario.name}: flown by {how}" + (" (demo)" if args.demo else ""))
        margin = summary["min_safety_margin_m"]
        print_table(
            [
                (
                    "status",
                    summary["status"]
                    + (f" ({summary['abort_reason']})" if summary["abort_reason"] else ""),
                ),
                (
                    "ticks",
                    f"{summary['ticks']} (dt median {summary['tick_dt_median_s'] * 1e3:.2f}"
                    f" ms, max {summary['tick_dt_max_s'] * 1e3:.2f} ms)",
                ),
                ("min safety margin", fmt(margin, "m")),
                ("QP infeasible ticks", str(summary["qp_infeasible_steps"])),
                *infeasible_rows(summary),
                ("lost followers", str(summary["lost_followers"] or "none")),
            ]
        )
        if summary.get("simulation_difference_max_m") is not None:
            print(f"  against the simulation: max {summary['simulation_difference_max_m']:.3f} m, "
                  f"rms {summary['simulation_difference_rms_m']:.3f} m")  # fmt: skip
        print(f"  written to {out}/ (result.h5, metrics.json, flight.json with every event, "
              "vehicles.toml)")  # fmt: skip
    if summary.get("signal") is not None:
        return EXIT_TERMINATED if summary["signal"] == signal.SIGTERM else EXIT_INTERRUPTED
    return flight_exit(summary)


def cmd_follower(args) -> int:
    from safehull.scenario.build import load_scenario

    require_station()
    from safehull.station.failsafes import StationError
    from safehull.station.run import run_follower

    scenario = load_scenario(args.scenario, parse_overrides(args.set))
    if not 1 <= args.id <= scenario.n_followers:
        raise UsageError(f"--id must be 1..{scenario.n_followers}")
    peer_faults = peer_fault_options(args)
    compile_notice(["law"], args.quiet)
    try:
        summary = run_follower(
            scenario, args.vehicles, args.id, args.log_out, peer_faults,
            on_event=None if args.quiet else print_event,
        )  # fmt: skip
    except StationError as exc:
        raise UsageError(str(exc)) from None
    if args.json:
        sys.stdout.write(strict_json(summary, indent=2) + "\n")
    if summary.get("signal") is not None:
        return EXIT_TERMINATED if summary["signal"] == signal.SIGTERM else EXIT_INTERRUPTED
    return flight_exit(summary)


def add_flight_commands(sub) -> None:
    """The sub-commands ``fly`` and ``follower``."""
    fly = sub.add_parser("fly", help="fly a scenario with PX4 vehicles over MAVLink")
    fly.add_argument("scenario", help="a .toml file or a shipped name ('safehull list')")
    fly.add_argument("--vehicles", help="VEHICLES.toml: followers to MAVLink endpoints")
    fly.add_argument(
        "--demo",
        action="store_true",
        help="fly simulated PX4 vehicles on loopback (safehull vehicle-sim)",
    )
    fly.add_argument(
        "--setpoint",
        choices=["attitude", "acceleration"],
        default="attitude",
        help="--demo only: the setpoint message",
    )
    fly.add_argument(
        "--kill-link-at",
        type=float,
        metavar="T",
        help="--demo: cut one vehicle's link T s after it enters offboard (see --kill-follower)",
    )
    fly.add_argument("--kill-follower", type=int, default=1,
                     help="the follower (1-based) the --kill-* options act on")  # fmt: skip
    fly.add_argument(
        "--kill-state-at",
        type=float,
        metavar="T",
        help="--demo: one vehicle stops streaming its state T s after it enters offboard",
    )
    fly.add_argument("--lost-action", choices=["land", "hold"], default="land",
                     help="--demo: what a vehicle gone stale is commanded to do")  # fmt: skip
    fly.add_argument(
        "--per-vehicle",
        action="store_true",
        help="each follower's law in its own process (safehull follower), over UDP",
    )
    fly.add_argument(
        "--kill-process-at",
        type=float,
        metavar="T",
        help="--per-vehicle: kill one follower's process T s into its mission",
    )
    add_peer_faults(fly)
    fly.add_argument(
        "--state-messages",
        choices=["local_position", "odometry"],
        default="local_position",
        help="--demo: what the vehicles stream",
    )
    fly.add_argument("--state-rate-hz", type=float, default=50.0,
                     help="--demo: how often the vehicles stream their state")  # fmt: skip
    fly.add_argument("--vehicle-streams", choices=["px4", "state"], default="px4",
                     help="--demo: PX4's onboard streams, or the state alone (many vehicles "
                          "simulated on the station's own cores)")  # fmt: skip
    fly.add_argument("--quiet", action="store_true", help="no event log on stderr")
    fly.add_argument(
        "--start-on-ground", action="store_true", help="--demo: vehicles start below the start"
    )
    fly.add_argument(
        "--signing", action="store_true", help="--demo: sign every message (MAVLink 2)"
    )
    fly.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                     help="override a scenario key, e.g. time.horizon_s=20")  # fmt: skip
    fly.add_argument("--out", help="record folder (default runs/fly-<scenario>-<timestamp>)")
    fly.add_argument("--force", action="store_true", help="replace an existing folder at --out")
    fly.add_argument("--json", action="store_true", help="print the flight summary as JSON")
    add_live_option(fly, "stream the mission live")
    fly.set_defaults(func=cmd_fly)

    fo = sub.add_parser("follower", help="one follower's law as its own process (per vehicle)")
    fo.add_argument("scenario", help="a .toml file or a shipped name (the station's own)")
    fo.add_argument("--vehicles", required=True, help="VEHICLES.toml, with each peer address")
    fo.add_argument("--id", type=int, required=True, help="the follower, 1-based")
    fo.add_argument("--log-out", help="write this follower's flight log (.npz) here")
    add_peer_faults(fo)
    fo.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a scenario key, e.g. time.horizon_s=20")  # fmt: skip
    fo.add_argument("--quiet", action="store_true", help="no event log on stderr")
    fo.add_argument("--json", action="store_true", help="print its summary as JSON")
    fo.set_defaults(func=cmd_follower)
