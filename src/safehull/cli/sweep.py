"""The sweep command: many runs over varied scenario keys (Dask workers, a Parquet table)."""

from __future__ import annotations

import sys
from pathlib import Path

from safehull._textio import strict_json
from safehull.cli.common import EXIT_DIVERGED, EXIT_OK, UsageError, compile_notice
from safehull.output import (
    safe_run_name,
)


def cmd_sweep(args) -> int:
    stem = Path(args.spec).stem
    out = Path(args.out) if args.out else Path("runs") / f"sweep-{safe_run_name(stem)}"
    return _sweep(args, args.spec, out, stem)


def _sweep(args, spec: str, out: Path, stem: str) -> int:
    """Run the sweep ``spec`` into ``out`` with the options of ``args``; print its counts."""
    try:
        import pyarrow  # noqa: F401

        if args.workers != 0 or args.scheduler:
            import distributed  # noqa: F401
    except ImportError:
        raise UsageError("sweeps need pyarrow and dask: pip install 'safehull[sweep]'") from None
    from safehull.sweep import print_progress, run_sweep

    if args.workers is not None and args.workers < 0:
        raise UsageError("--workers must be >= 0 (0: run here, one after the other)")
    dashboard = None
    if args.dashboard is not None:
        if args.workers == 0 or args.scheduler:
            raise UsageError("--dashboard serves the local cluster's: not with --workers 0 "
                             "or --scheduler (the scheduler's own is printed)")  # fmt: skip
        try:
            import bokeh  # noqa: F401
        except ImportError:
            raise UsageError(
                "Dask's dashboard needs bokeh: pip install 'safehull[sweep]'"
            ) from None
        dashboard = args.dashboard

    def announce(link: str) -> None:
        sys.stderr.write(f"dask dashboard: {link}\n")
        sys.stderr.flush()

    compile_notice(["simulator"], args.quiet)  # each worker loads it; the first compiles it
    counts = run_sweep(spec, out, args.workers, args.scheduler,
                       progress=None if args.quiet else print_progress, dashboard=dashboard,
                       on_dashboard=None if args.quiet else announce)  # fmt: skip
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
              "sweep_violation.png, sweep_metrics.png, sweep.json)")  # fmt: skip
    return EXIT_OK if counts["rows"] == counts["runs"] else EXIT_DIVERGED


#: What ``compare-methods`` runs by default: the shipped spec's scenarios
#: (sweeps/methods.toml), every safety.method, the HOCBF with gains [2, 1].
COMPARED_SCENARIOS = ("paper-ecbf", "corridor-walls", "obstacle-field", "swap-6",
                      "crowd-pillars", "packed-swarm")  # fmt: skip
COMPARED_METRICS = ("status", "min_safety_margin_m", "min_obstacle_margin_m",
                    "min_wall_margin_m", "collision_steps", "qp_infeasible_steps",
                    "deadlocks_left", "containment_error_final_max_m",
                    "containment_error_rms_tail_max_m", "max_input_violation",
                    "time_per_follower_period_us")  # fmt: skip


def cmd_compare_methods(args) -> int:
    """Every safety.method on the same scenarios (a sweep over ``safety.method``), then
    the table, the figure and the page."""
    import tomli_w

    from safehull.atomic import write_text_atomic
    from safehull.cli.common import parse_overrides
    from safehull.control.braking import SAFETY_METHODS
    from safehull.views.methods_page import write_methods_page

    methods = args.methods or list(SAFETY_METHODS)
    unknown = [m for m in methods if m not in SAFETY_METHODS]
    if unknown:
        raise UsageError(f"--methods: unknown {', '.join(unknown)} (one of "
                         f"{', '.join(SAFETY_METHODS)})")  # fmt: skip
    fixed = {"safety.hocbf_gains": [2.0, 1.0]} | parse_overrides(args.set)
    spec = {"scenario": list(args.scenarios or COMPARED_SCENARIOS), "set": fixed,
            "metrics": list(COMPARED_METRICS), "grid": {"safety.method": methods}}  # fmt: skip
    out = Path(args.out) if args.out else Path("runs") / "compare-methods"
    out.mkdir(parents=True, exist_ok=True)
    text = ("# Made by safehull compare-methods; `safehull sweep` on this file runs it again.\n"
            + tomli_w.dumps(spec))  # fmt: skip
    spec_path = out / "compare-methods.toml"
    write_text_atomic(spec_path, text)
    code = _sweep(args, str(spec_path), out, "compare-methods")
    import pyarrow.parquet as pq

    rows = pq.read_table(out / "metrics.parquet").to_pylist()
    order = ([Path(s).stem for s in spec["scenario"]], methods)
    paths = write_methods_page(rows, out, text, order)
    if not args.json and not args.quiet:
        print((out / "methods.md").read_text(encoding="utf-8"))
        print(f"  written to {out}/ ({', '.join(p.name for p in paths)}, metrics.parquet)")
    return code


def add_sweep_command(sub) -> None:
    """The sub-commands ``sweep`` and ``compare-methods``."""
    sw = sub.add_parser("sweep", help="many runs over varied scenario keys (Dask, Parquet)")
    sw.add_argument("spec", help="SPEC.toml: the scenario, the grid and/or random draws")
    sw.add_argument("--out", help="the sweep's folder (default runs/sweep-<spec>); resumes")
    _add_run_options(sw)
    sw.set_defaults(func=cmd_sweep)
    cm = sub.add_parser("compare-methods", help="every safety.method on the same scenarios: "
                        "a table, a figure and a page (a sweep over safety.method)")  # fmt: skip
    cm.add_argument("scenarios", nargs="*", help="scenario names or TOML paths (default: the "
                    f"six of sweeps/methods.toml: {', '.join(COMPARED_SCENARIOS)})")  # fmt: skip
    cm.add_argument("--methods", nargs="+", help="the methods (default: every safety.method)")
    cm.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="an override of every run (default safety.hocbf_gains=[2,1])")  # fmt: skip
    cm.add_argument("--out", help="the folder (default runs/compare-methods); resumes")
    _add_run_options(cm)
    cm.set_defaults(func=cmd_compare_methods)


def _add_run_options(parser) -> None:
    """Where and how a sweep's runs go: Dask workers or a scheduler, and the output."""
    parser.add_argument("--workers", type=int, help="Dask worker processes (default: the "
                        "cores; 0: here, serially)")  # fmt: skip
    parser.add_argument("--scheduler", help="address of an existing Dask scheduler")
    parser.add_argument("--dashboard", nargs="?", const=":8787", metavar="[HOST]:PORT",
                        help="serve Dask's dashboard for the local cluster (default :8787; "
                             ":0 any free port) and print its address")  # fmt: skip
    parser.add_argument("--quiet", action="store_true", help="no progress, print nothing")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
