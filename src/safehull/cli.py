"""Command line: ``safehull run | list | validate | schema | compare``.

Exit status: 0 success, 2 bad input (scenario, paths, options), 3 the run diverged
(non-finite state), 1 an internal error (set SAFEHULL_DEBUG=1 for the traceback).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import tomllib
from datetime import datetime
from pathlib import Path

EXIT_OK, EXIT_INTERNAL, EXIT_INPUT, EXIT_DIVERGED = 0, 1, 2, 3


class UsageError(Exception):
    """Bad command-line input: reported as one line, exit status 2."""


def _parse_overrides(items: list[str]) -> dict:
    out = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise UsageError(f"--set expects KEY=VALUE (TOML value), got '{item}'")
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw
        out[key.strip()] = value
    return out


class _Progress:
    """A one-line progress bar on stderr, shown only once a run has taken over 1 s."""

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self.start = time.perf_counter()
        self.shown = False

    def __call__(self, fraction: float) -> None:
        if not self.enabled or time.perf_counter() - self.start < 1.0:
            return
        self.shown = True
        width = 30
        filled = int(round(width * fraction))
        sys.stderr.write(f"\r  [{'#' * filled}{'.' * (width - filled)}] {100 * fraction:5.1f} %")
        sys.stderr.flush()

    def close(self) -> None:
        if self.shown:
            sys.stderr.write("\n")


def _fmt(value, unit: str = "", digits: int = 3) -> str:
    if value is None:
        return "-"
    if isinstance(value, list):
        return ", ".join(_fmt(v, "", digits) for v in value) + (f" {unit}" if unit else "")
    if isinstance(value, float):
        return f"{value:.{digits}g}" + (f" {unit}" if unit else "")
    return f"{value}" + (f" {unit}" if unit else "")


def summary_rows(metrics: dict) -> list[tuple[str, str]]:
    """The lines of the summary table of a run."""
    m = metrics
    pair = m.get("min_safety_margin_pair")
    when = m.get("min_safety_margin_time_s")
    where = f" (pair {pair[0]}-{pair[1]}, t = {when:.2f} s)" if pair and when is not None else ""
    rows = [
        (
            "status",
            m["status"]
            + (f" at t = {m['diverged_at_s']:.3f} s" if m.get("diverged_at_s") is not None else ""),
        ),
        ("min safety margin", _fmt(m["min_safety_margin_m"], "m") + where),
        (
            "collision steps",
            _fmt(m["collision_steps"])
            + (
                f" (first at {m['first_collision_time_s']:.2f} s)"
                if m.get("first_collision_time_s") is not None
                else ""
            ),
        ),
        (f"max input violation ({m['input_form']})", _fmt(m["max_input_violation"], "m/s^2")),
        ("containment error, final", _fmt(m["containment_error_final_m"], "m")),
        ("containment error, RMS last 10 %", _fmt(m["containment_error_rms_tail_m"], "m")),
        (
            "max distance to leaders' hull",
            _fmt(m["hull_distance_max_m"], "m") + f" (t >= {m['transient_s']:.1f} s)",
        ),
        (
            "FTO settle time / bound T2",
            f"{_fmt(m['fto_settle_time_s'], 's')} / {_fmt(m['fto_bound_s'], 's')}",
        ),
        (
            "ESO error RMS / bound zeta1",
            f"{_fmt(m['eso_error_rms'], 'm/s^2')} / {_fmt(m['eso_error_bound'], 'm/s^2')}",
        ),
        (
            "QP modified / infeasible",
            f"{100 * m['qp_modified_fraction']:.1f} % / {m['qp_infeasible_steps']} samples",
        ),
        (
            "QP certificate failed (exact path used)",
            f"{m.get('qp_fallback_steps', 0)} samples",
        ),
        (
            "engine time",
            f"{m['wall_time_s']:.3f} s for {m['simulated_time_s']:.1f} s simulated "
            f"({_fmt(m['realtime_factor'], 'x real time', 4)})",
        ),
    ]
    return rows


def print_table(rows: list[tuple[str, str]], stream=None) -> None:
    stream = stream or sys.stdout
    width = max(len(k) for k, _ in rows)
    for key, value in rows:
        stream.write(f"  {key:<{width}}  {value}\n")


def cmd_run(args) -> int:
    from .results import simulate
    from .scenario import load_scenario

    scenario = load_scenario(args.scenario, _parse_overrides(args.set))
    out = (
        Path(args.out)
        if args.out
        else Path("runs") / (f"{scenario.name}-{datetime.now().strftime('%Y%m%d-%H%M%S')}")
    )
    chatty = not (args.quiet or args.json)

    def on_compile():
        if chatty:
            sys.stderr.write("compiling (first run only) ...\n")
            sys.stderr.flush()

    progress = _Progress(chatty and sys.stderr.isatty())
    result = simulate(scenario, progress=progress, on_compile=on_compile)
    progress.close()
    t0 = time.perf_counter()
    result.save(out, figures=not args.no_figures)
    saved = time.perf_counter() - t0
    if args.json:
        json.dump({"out": str(out), "metrics": result.metrics}, sys.stdout, indent=2)
        sys.stdout.write("\n")
    elif not args.quiet:
        print(f"{scenario.name}: {scenario.config.description}")
        print_table(summary_rows(result.metrics))
        print(
            f"  written to {out}/ (result.h5, metrics.json"
            + ("" if args.no_figures else ", figures")
            + f") in {saved:.2f} s"
        )
    if result.metrics["status"] != "ok":
        sys.stderr.write(
            f"error: the run diverged (non-finite state) at t = "
            f"{result.metrics['diverged_at_s']:.3f} s; results up to then are in "
            f"{out}/\n"
        )
        return EXIT_DIVERGED
    return EXIT_OK


def cmd_list(args) -> int:
    from .scenario import shipped_scenarios

    items = shipped_scenarios()
    if args.json:
        json.dump(items, sys.stdout, indent=2)
        sys.stdout.write("\n")
        return EXIT_OK
    width = max(len(k) for k in items)
    for name, description in items.items():
        print(f"  {name:<{width}}  {description}")
    return EXIT_OK


def cmd_validate(args) -> int:
    from .scenario import load_scenario

    scenario = load_scenario(args.file, _parse_overrides(args.set))
    facts = {
        "name": scenario.name,
        "followers": scenario.n_followers,
        "leaders": scenario.graph.n_leaders,
        "steps": scenario.steps,
        "containment_weights": scenario.graph.weights.tolist(),
        "lambda_min_T1": scenario.graph.lambda_min,
        "lambda_max_T1": scenario.graph.lambda_max,
        "fto_bound_s": scenario.fto_bound,
        "leader_accel_max": scenario.leader_accel_max,
        "disturbance_bound": scenario.disturbance_bound,
        "disturbance_rate_bound": scenario.disturbance_rate_bound,
        "eso_error_bound": scenario.eso_error_bound,
        "ecbf_gains": scenario.ecbf_gains.tolist(),
    }
    if args.json:
        json.dump({"valid": True, **facts}, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(f"{args.file}: valid")
        print_table(
            [
                (
                    k,
                    _fmt(v)
                    if not isinstance(v, list) or not v or not isinstance(v[0], list)
                    else "; ".join(_fmt(r) for r in v),
                )
                for k, v in facts.items()
            ]
        )
    return EXIT_OK


def cmd_schema(args) -> int:
    from .scenario import scenario_schema

    json.dump(scenario_schema(), sys.stdout, indent=2)
    sys.stdout.write("\n")
    return EXIT_OK


def cmd_compare(args) -> int:
    from .figures import save_comparison
    from .results import load_result

    results = []
    for directory in (args.dir_a, args.dir_b):
        try:
            results.append(load_result(directory))
        except (FileNotFoundError, OSError, KeyError) as exc:
            raise UsageError(f"{directory}: cannot read a run ({exc})") from None
    a, b = results
    out = Path(args.out) if args.out else Path(args.dir_b)
    save_comparison(a, b, out)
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
        json.dump(
            {
                "out": str(out),
                a.scenario_name: {k: a.metrics.get(k) for k in keys},
                b.scenario_name: {k: b.metrics.get(k) for k in keys},
            },
            sys.stdout,
            indent=2,
        )
        sys.stdout.write("\n")
    else:
        width = max(len(k) for k in keys)
        print(f"  {'metric':<{width}}  {a.scenario_name:>18}  {b.scenario_name:>18}")
        for k in keys:
            print(f"  {k:<{width}}  {_fmt(a.metrics.get(k)):>18}  {_fmt(b.metrics.get(k)):>18}")
        print(f"  figures: {out}/compare_*.png|pdf")
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="safehull",
        description="Safety-critical containment control of quadrotor teams (ECBF-QP).",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="simulate a scenario; write result.h5, metrics, figures")
    run.add_argument("scenario", help="a .toml file or a shipped name (see 'safehull list')")
    run.add_argument("--out", help="output directory (default runs/<scenario>-<timestamp>)")
    run.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a scenario key, e.g. --set time.horizon_s=20",
    )
    run.add_argument("--no-figures", action="store_true", help="skip the figures")
    run.add_argument("--quiet", action="store_true", help="print nothing on success")
    run.add_argument("--json", action="store_true", help="print the metrics as JSON")
    run.set_defaults(func=cmd_run)

    lst = sub.add_parser("list", help="list the shipped scenarios")
    lst.add_argument("--json", action="store_true")
    lst.set_defaults(func=cmd_list)

    val = sub.add_parser("validate", help="check a scenario file and print what it implies")
    val.add_argument("file")
    val.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    val.add_argument("--json", action="store_true")
    val.set_defaults(func=cmd_validate)

    sch = sub.add_parser("schema", help="print the JSON schema of scenario files")
    sch.set_defaults(func=cmd_schema)

    cmp_ = sub.add_parser("compare", help="overlay two runs (e.g. nominal vs ECBF)")
    cmp_.add_argument("dir_a")
    cmp_.add_argument("dir_b")
    cmp_.add_argument("--out", help="where to write compare_* figures (default DIR_B)")
    cmp_.add_argument("--json", action="store_true")
    cmp_.set_defaults(func=cmd_compare)
    return parser


def main(argv: list[str] | None = None) -> int:
    from .scenario import ScenarioError

    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ScenarioError as exc:
        for line in str(exc).splitlines():
            sys.stderr.write(f"error: {line}\n")
        return EXIT_INPUT
    except UsageError as exc:
        sys.stderr.write(f"error: {exc}\n")
        return EXIT_INPUT
    except KeyboardInterrupt:
        sys.stderr.write("interrupted\n")
        return 130
    except Exception as exc:  # noqa: BLE001 - the last line of defence of a CLI
        if os.environ.get("SAFEHULL_DEBUG"):
            raise
        sys.stderr.write(
            f"internal error: {type(exc).__name__}: {exc} "
            "(set SAFEHULL_DEBUG=1 for the traceback; please report it)\n"
        )
        return EXIT_INTERNAL


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
