"""Command line: ``safehull run | list | validate | schema | compare | report | animate |
fly | follower | sweep | compare-methods | mocap | vehicle-sim | export | warmup``.

Exit status: 0 success, 2 bad input (scenario, paths, options, a result file, a closed
output pipe), 3 the run diverged (non-finite state) or the flight was aborted, 4 the run
lost a safety margin (status "unsafe"; waived by --allow-unsafe or the scenario's
``safety.allow_unsafe``), 130
interrupted (Ctrl-C; the samples so far are written, status "interrupted"), 143
terminated (SIGTERM), 1 an internal error or a failed write (set SAFEHULL_DEBUG=1 for the
traceback).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys

from safehull._textio import shorten
from safehull.cli.common import (
    EXIT_INPUT,
    EXIT_INTERNAL,
    EXIT_INTERRUPTED,
    EXIT_TERMINATED,
    UsageError,
)
from safehull.cli.flights import add_flight_commands
from safehull.cli.foxglove import add_foxglove_commands
from safehull.cli.results import add_result_commands
from safehull.cli.scenarios import add_scenario_commands
from safehull.cli.signals import Terminated, TerminateHandler, catch_swallowed_interrupts
from safehull.cli.sweep import add_sweep_command
from safehull.cli.vehicles import add_vehicle_commands
from safehull.cli.warmup import add_warmup_command
from safehull.output import (
    RunFolderError,
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="safehull",
        description="Safety-critical containment control of quadrotor teams (ECBF-QP).",
    )
    from safehull._version import __version__

    parser.add_argument("--version", action="version", version=f"safehull {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    # in the order --help has always listed them
    for add in (add_scenario_commands, add_result_commands, add_flight_commands,
                add_sweep_command, add_vehicle_commands, add_foxglove_commands,
                add_warmup_command):  # fmt: skip
        add(sub)
    parser.set_defaults(commands=sub.choices)
    return parser


def parse_arguments(parser: argparse.ArgumentParser, argv) -> argparse.Namespace:
    """The parsed command line; an unknown option is the sub-command's error (its usage,
    and the nearest option it has), not the top level's."""
    import difflib

    args, unknown = parser.parse_known_args(argv)
    if unknown:
        command = args.commands[args.command]
        options = [o for a in command._actions for o in a.option_strings]
        flag = next((u for u in unknown if u.startswith("--")), "").split("=")[0]
        near = difflib.get_close_matches(flag, options, n=1) if flag else []
        hint = f" (did you mean {near[0]}?)" if near else ""
        command.error(f"unrecognized arguments: {' '.join(unknown)}{hint}")
    return args


def main(argv: list[str] | None = None) -> int:
    """The ``safehull`` command. Returns the exit status (see the module docstring)."""
    from safehull.config.errors import ScenarioError

    received: list[int] = []
    previous = signal.getsignal(signal.SIGTERM)
    with contextlib.suppress(ValueError):  # not the main thread: leave SIGTERM alone
        signal.signal(signal.SIGTERM, TerminateHandler(received))
    try:
        args = parse_arguments(build_parser(), argv)
        args.received_signals = received
        with catch_swallowed_interrupts():
            return args.func(args)
    except SystemExit as exc:  # argparse: --help, --version, bad options (code 2)
        return int(exc.code or 0) if not isinstance(exc.code, str) else EXIT_INPUT
    except ScenarioError as exc:
        for line in str(exc).splitlines():
            sys.stderr.write(f"error: {line}\n")
        return EXIT_INPUT
    except (UsageError, RunFolderError) as exc:
        sys.stderr.write(f"error: {shorten(exc, 500)}\n")
        return EXIT_INPUT
    except BrokenPipeError:
        # The reader went away (e.g. '| head -1'): stop quietly.
        with contextlib.suppress(OSError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_INPUT
    except Terminated:
        sys.stderr.write("terminated\n")
        return EXIT_TERMINATED
    except KeyboardInterrupt:
        sys.stderr.write("interrupted\n")
        return EXIT_INTERRUPTED
    except Exception as exc:  # noqa: BLE001 - the last line of defence of a CLI
        if os.environ.get("SAFEHULL_DEBUG"):
            raise
        sys.stderr.write(
            f"internal error: {type(exc).__name__}: {shorten(exc, 300)} "
            "(set SAFEHULL_DEBUG=1 for the traceback; please report it)\n"
        )
        return EXIT_INTERNAL
    finally:
        with contextlib.suppress(ValueError, TypeError):
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
