"""Foxglove on the command line: ``export RUN --mcap`` (a file), and the ``--foxglove``
option of ``run`` (the finished run played back live) and ``fly`` (the flight live)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from safehull.cli.common import EXIT_INTERNAL, EXIT_OK, Progress, UsageError

#: Where the live view listens when ``--foxglove`` is given without an address (Foxglove's
#: default WebSocket address).
DEFAULT_ADDRESS = "127.0.0.1:8765"

#: Seconds a finished playback keeps its server up for connected viewers.
LINGER_S = 5.0

OPEN_HINT = "in Foxglove: Open connection > Foxglove WebSocket"


def address(text: str) -> tuple[str, int]:
    """argparse type of ``--foxglove``: ``[HOST:]PORT`` -> (host, port), loopback by default."""
    host, _, port = text.rpartition(":")
    try:
        number = int(port)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"'{text}' is not [HOST:]PORT (e.g. 8765 or 0.0.0.0:8765)"
        ) from None
    if not 0 <= number <= 65535:
        raise argparse.ArgumentTypeError(f"port {number} is outside 0..65535")
    return host or "127.0.0.1", number


def add_live_option(parser, what: str) -> None:
    parser.add_argument(
        "--foxglove",
        nargs="?",
        const=address(DEFAULT_ADDRESS),
        type=address,
        metavar="[HOST:]PORT",
        help=f"{what} on a Foxglove WebSocket (default {DEFAULT_ADDRESS}; port 0: any free "
        "one; needs pip install 'safehull[foxglove]')",
    )


def _foxglove_or_usage() -> None:
    try:  # the views' own message when the optional extra is missing
        import safehull.views.foxglove_world  # noqa: F401
    except ImportError as exc:
        raise UsageError(str(exc)) from None


def open_view(make, where: tuple[str, int]):
    """A live view from ``make()``; a port in use or a bad host is a usage error."""
    _foxglove_or_usage()
    try:
        return make()
    except (OSError, RuntimeError, ValueError) as exc:
        raise UsageError(f"--foxglove: cannot listen on {where[0]}:{where[1]} ({exc})") from None


def serve_run(result, where: tuple[str, int], speed: float) -> None:
    """Play a finished run live once a Foxglove client subscribes (Ctrl-C ends it)."""
    from safehull.views.foxglove_live import replay, result_view

    view = open_view(lambda: result_view(result, *where), where)
    try:
        sys.stderr.write(
            f"foxglove: {view.url} ({OPEN_HINT}); the run plays at {speed:g}x "
            "when a client subscribes (Ctrl-C ends it)\n"
        )
        sys.stderr.flush()
        while not view.subscribed.wait(0.5):
            pass
        sent = replay(result, view, speed)
        # The last samples reach the viewers before the server stops: until they leave, or
        # LINGER_S (a viewer that stays connected sees the end, then the command ends).
        view.wait_until_unsubscribed(LINGER_S)
        sys.stderr.write(f"foxglove: played {sent} samples\n")
    except KeyboardInterrupt:
        sys.stderr.write("foxglove: live view stopped\n")
    finally:
        view.close()


def flight_view(scenario, where: tuple[str, int]):
    """A live view of a flight of ``scenario`` and the station's per-tick publisher."""
    import numpy as np

    from safehull.control.ecbf import downwash_metric
    from safehull.leaders import evaluate_leaders
    from safehull.run import scenario_params
    from safehull.views.foxglove_live import FlightPublisher, LiveView
    from safehull.views.mcap_export import padded_bounds

    t = np.linspace(0.0, scenario.horizon, 200)
    leaders, _, _ = evaluate_leaders(scenario.maneuver, t)
    points = np.concatenate([leaders.reshape(-1, 3), scenario.initial_position])
    bounds = padded_bounds(points, scenario.safe_distance, scenario.downwash_scale, 1.0)
    view = open_view(lambda: LiveView(scenario_params(scenario), bounds, *where), where)
    publisher = FlightPublisher(
        view,
        lambda t: evaluate_leaders(scenario.maneuver, np.array([t]))[0][0],
        downwash_metric(scenario.downwash_scale),
        scenario.safe_distance,
    )
    sys.stderr.write(f"foxglove: {view.url} ({OPEN_HINT}); the mission's ticks stream live\n")
    return view, publisher


def cmd_export(args) -> int:
    from safehull.cli.results import load_runs, written_or_reported

    if not args.mcap:
        raise UsageError("export needs a format: --mcap (a file for Foxglove)")
    if args.rate_hz < 0:
        raise UsageError("--rate-hz must be >= 0 (0: every logged sample)")
    _foxglove_or_usage()
    from safehull.views.mcap_export import export_mcap

    (result,) = load_runs([args.run])
    out = Path(args.out) if args.out else Path(args.run) / "run.mcap"
    progress = Progress(not args.quiet and sys.stderr.isatty())
    written = []

    def write():
        written.append(export_mcap(result, out, args.rate_hz or None, progress))

    try:
        ok = written_or_reported(write, args.run, "cannot export", f"the MCAP file {out}")
    finally:
        progress.close()
    if not ok:
        return EXIT_INTERNAL
    if not args.quiet:
        path, samples = written[0]
        print(
            f"mcap: {path} ({samples} samples, {path.stat().st_size / 1e6:.1f} MB); "
            "in Foxglove: Open local file"
        )
    return EXIT_OK


def add_foxglove_commands(sub) -> None:
    """The sub-command ``export``."""
    exp = sub.add_parser("export", help="a run in another format: --mcap (Foxglove)")
    exp.add_argument("run", help="a run folder")
    exp.add_argument(
        "--mcap",
        action="store_true",
        help="an MCAP file with Foxglove's schemas (scene, frames, poses, series)",
    )
    exp.add_argument("--out", help="the file (default RUN/run.mcap)")
    exp.add_argument(
        "--rate-hz",
        type=float,
        default=50.0,
        help="samples per second of run time (0: every logged sample)",
    )
    exp.add_argument("--quiet", action="store_true", help="print nothing on success")
    exp.set_defaults(func=cmd_export)
