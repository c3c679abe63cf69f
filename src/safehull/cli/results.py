"""The commands on finished runs: compare (figures of two runs), report (an HTML page of one or
two), animate (a video)."""

from __future__ import annotations

import sys
from pathlib import Path

from safehull._textio import shorten, strict_json
from safehull.cli.common import EXIT_INTERNAL, EXIT_OK, Progress, UsageError, fmt


def load_runs(directories) -> list:
    """The results of run folders; a folder that is not a readable run is a usage error."""
    from safehull.results.result import ResultFileError, load_result

    results = []
    for directory in directories:
        try:
            results.append(load_result(directory))
        except ResultFileError as exc:
            raise UsageError(f"cannot read a run: {shorten(exc, 300)}") from None
    return results


def written_or_reported(write, runs: str, problem: str, target: str) -> bool:
    """Call ``write()`` for views of loaded runs: contents it cannot use are a usage error
    (``runs: problem (why)``); a failed write is reported on stderr and gives False."""
    from safehull.results.result import ResultFileError

    try:
        write()
    except (ResultFileError, KeyError, IndexError, ValueError) as exc:
        raise UsageError(f"{runs}: {problem} ({exc})") from None
    except OSError as exc:
        sys.stderr.write(f"error: cannot write {target}: {exc.strerror}\n")
        return False
    return True


def cmd_report(args) -> int:
    from safehull.output import REPORT_FILE, safe_run_name
    from safehull.views.report import write_report

    if len(args.runs) > 2:
        raise UsageError("report takes one run folder, or two to show one above the other")
    results = load_runs(args.runs)
    if args.out:
        out = Path(args.out)
    elif len(args.runs) == 1:
        out = Path(args.runs[0]) / REPORT_FILE
    else:
        out = Path(args.runs[1]) / f"report-vs-{safe_run_name(Path(args.runs[0]).name)}.html"
    labels = [Path(d).name or r.scenario_name for d, r in zip(args.runs, results, strict=True)]
    if not written_or_reported(lambda: write_report(results, out, labels), ", ".join(args.runs),
                    "cannot make a report", f"the report {out}"):  # fmt: skip
        return EXIT_INTERNAL
    print(f"report: {out} ({out.stat().st_size / 1e6:.1f} MB)")
    return EXIT_OK


def cmd_animate(args) -> int:
    from safehull.views.animate import animate

    (result,) = load_runs([args.run])
    out = Path(args.out) if args.out else Path(args.run) / "flight.mp4"
    progress = Progress(not args.quiet and sys.stderr.isatty())
    try:
        path, frames = animate(result, out, speed=args.speed, fps=args.fps, plane=args.plane,
                               progress=progress)  # fmt: skip
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    except OSError as exc:
        sys.stderr.write(f"error: cannot write the animation {out}: {exc.strerror}\n")
        return EXIT_INTERNAL
    finally:
        progress.close()
    if path != out and not args.quiet:
        sys.stderr.write(f"note: no mp4 encoder (pip install 'safehull[video]'): wrote {path}\n")
    if not args.quiet:
        print(f"animation: {path} ({frames} frames, {path.stat().st_size / 1e6:.1f} MB)")
    return EXIT_OK


def cmd_compare(args) -> int:
    from safehull.views.figures import save_comparison

    a, b = load_runs([args.dir_a, args.dir_b])
    out = Path(args.out) if args.out else Path(args.dir_b)
    if not written_or_reported(lambda: save_comparison(a, b, out), f"{args.dir_a}, {args.dir_b}",
                    "not comparable runs", f"the figures to {out}/"):  # fmt: skip
        return EXIT_INTERNAL
    keys = [
        "min_safety_margin_m",
        "collision_steps",
        "max_input_violation",
        "containment_error_final_max_m",
        "containment_error_rms_tail_max_m",
        "hull_distance_max_m",
        "qp_modified_fraction",
        "qp_infeasible_steps",
    ]
    if args.json:
        table = {
            "out": str(out),
            a.scenario_name: {k: a.metrics.get(k) for k in keys},
            b.scenario_name: {k: b.metrics.get(k) for k in keys},
        }
        sys.stdout.write(strict_json(table, indent=2) + "\n")
    else:
        width = max(len(k) for k in keys)
        print(f"  {'metric':<{width}}  {a.scenario_name:>18}  {b.scenario_name:>18}")
        for k in keys:
            print(f"  {k:<{width}}  {fmt(a.metrics.get(k)):>18}  {fmt(b.metrics.get(k)):>18}")
        print(f"  figures: {out}/compare_*.png|pdf")
    return EXIT_OK


def add_result_commands(sub) -> None:
    """The sub-commands ``compare``, ``report``, ``animate``."""
    cmp_ = sub.add_parser("compare", help="overlay two runs (e.g. nominal vs ECBF)")
    cmp_.add_argument("dir_a", help="the first run folder (e.g. the nominal run)")
    cmp_.add_argument("dir_b", help="the second run folder (e.g. the ECBF run)")
    cmp_.add_argument("--out", help="where to write compare_* figures (default DIR_B)")
    cmp_.add_argument("--json", action="store_true", help="print the table as JSON")
    cmp_.set_defaults(func=cmd_compare)

    rep = sub.add_parser("report", help="an interactive HTML report of a run (or two)")
    rep.add_argument("runs", nargs="+", metavar="RUN", help="one run folder, or two (stacked)")
    rep.add_argument("--out", help="the page (default RUN/report.html; two runs: "
                                   "RUN_B/report-vs-<RUN_A>.html)")  # fmt: skip
    rep.set_defaults(func=cmd_report)

    ani = sub.add_parser("animate", help="an animation of a run (.mp4, or .gif)")
    ani.add_argument("run", help="a run folder")
    ani.add_argument("--out", help="the file (.mp4 or .gif; default RUN/flight.mp4)")
    ani.add_argument("--speed", type=float, default=4.0, help="flight seconds per second")
    ani.add_argument("--fps", type=float, default=20.0, help="frames per second")
    ani.add_argument("--plane", choices=["auto", "3d", "xy", "xz"], default="auto",
                     help="the view (auto: x-y for a level team, else 3-D)")  # fmt: skip
    ani.add_argument("--quiet", action="store_true", help="no progress, print nothing")
    ani.set_defaults(func=cmd_animate)
