"""The sweep command: many runs over varied scenario keys (Dask workers, a Parquet table)."""

from __future__ import annotations

import sys
from pathlib import Path

from safehull._textio import strict_json
from safehull.cli.common import EXIT_DIVERGED, EXIT_OK, UsageError
from safehull.output import (
    safe_run_name,
)


def cmd_sweep(args) -> int:
    try:
        import pyarrow  # noqa: F401

        if args.workers != 0 or args.scheduler:
            import distributed  # noqa: F401
    except ImportError:
        raise UsageError("sweeps need pyarrow and dask: pip install 'safehull[sweep]'") from None
    from safehull.sweep import print_progress, run_sweep

    if args.workers is not None and args.workers < 0:
        raise UsageError("--workers must be >= 0 (0: run here, one after the other)")
    stem = Path(args.spec).stem
    out = Path(args.out) if args.out else Path("runs") / f"sweep-{safe_run_name(stem)}"
    counts = run_sweep(args.spec, out, args.workers, args.scheduler,
                       progress=None if args.quiet else print_progress)  # fmt: skip
    if args.json:
        sys.stdout.write(strict_json({"out": str(out)} | counts, indent=2) + "\n")
    else:
        print(
            f"sweep {stem}: {counts['rows']} of {counts['runs']} runs recorded "
            f"({counts['already_done']} already done, {counts['ran']} run now: "
            f"{counts['ok']} ok, {counts['unsafe']} unsafe (lost a margin), "
            f"{counts['invalid']} invalid, {counts['error']} failed)"
        )
        print(f"  written to {out}/ (metrics.parquet, runs/, sweep_margin.png, "
              "sweep_violation.png, sweep.json)")  # fmt: skip
    return EXIT_OK if counts["rows"] == counts["runs"] else EXIT_DIVERGED


def add_sweep_command(sub) -> None:
    """The sub-commands ``sweep``."""
    sw = sub.add_parser("sweep", help="many runs over varied scenario keys (Dask, Parquet)")
    sw.add_argument("spec", help="SPEC.toml: the scenario, the grid and/or random draws")
    sw.add_argument("--out", help="the sweep's folder (default runs/sweep-<spec>); resumes")
    sw.add_argument("--workers", type=int, help="Dask worker processes (default: the cores; "
                    "0: here, serially)")  # fmt: skip
    sw.add_argument("--scheduler", help="address of an existing Dask scheduler")
    sw.add_argument("--quiet", action="store_true")
    sw.add_argument("--json", action="store_true")
    sw.set_defaults(func=cmd_sweep)
