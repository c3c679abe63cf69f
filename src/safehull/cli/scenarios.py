"""The commands on scenarios: run (simulate, write the run folder, print the summary), list,
validate, schema."""

from __future__ import annotations

import json
import sys
from datetime import datetime
from pathlib import Path

from safehull._textio import strict_json
from safehull.cli.common import (
    EXIT_DIVERGED,
    EXIT_INTERNAL,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_TERMINATED,
    EXIT_UNSAFE,
    Progress,
    UsageError,
    fmt,
    infeasible_rows,
    numbered,
    parse_overrides,
    print_table,
)
from safehull.cli.foxglove import add_live_option
from safehull.cli.signals import interrupt_once
from safehull.metrics.safety import describe_loss
from safehull.output import (
    prepare_output,
    safe_run_name,
    write_run,
)


def _deadlock_rows(m: dict) -> list[tuple[str, str]]:
    """The deadlock line (control.deadlock), when any follower stalled."""
    if not m.get("deadlocks_detected"):
        return []
    left = m.get("stalled_at_end") or []
    unreachable = m.get("unreachable_goal_at_end") or []
    end = f"; stalled at the end: {numbered(left)}" if left else "; none left"
    if unreachable:
        end += (f" (goal out of reach: {numbered(unreachable)}: x_d inside a wall's"
                " or obstacle's keep-out, or next to a follower whose is)")  # fmt: skip
    return [("deadlocks", f"{m['deadlocks_detected']} detected, "
                          f"{m['stalled_time_s']:.1f} follower-s stalled{end}")]  # fmt: skip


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
        *(("safety lost", describe_loss(loss)) for loss in m.get("safety_lost") or []),
        ("safety method", m.get("safety_method", "ecbf")),
        *_deadlock_rows(m),
        *infeasible_rows(m),
        ("min safety margin", fmt(m["min_safety_margin_m"], "m") + where),
        (
            "collision steps",
            fmt(m["collision_steps"])
            + (
                f" (first at {m['first_collision_time_s']:.2f} s)"
                if m.get("first_collision_time_s") is not None
                else ""
            ),
        ),
        (f"max input violation ({m['input_form']})", fmt(m["max_input_violation"], "m/s^2")),
    ]
    for kind in ("wall", "obstacle"):
        if m.get(f"min_{kind}_margin_m") is not None:
            rows.append(
                (
                    f"min {kind} margin",
                    fmt(m[f"min_{kind}_margin_m"], "m")
                    + f" (follower {m[f'min_{kind}_margin_follower']}, {kind} "
                    + f"{m[f'min_{kind}_margin_{kind}']}, "
                    + f"t = {m[f'min_{kind}_margin_time_s']:.2f} s)",
                )
            )
    rows += [
        ("containment error, final", fmt(m["containment_error_final_m"], "m")),
        ("containment error, RMS last 10 %", fmt(m["containment_error_rms_tail_m"], "m")),
        (
            "max distance to leaders' hull",
            fmt(m["hull_distance_max_m"], "m") + f" (t >= {m['transient_s']:.1f} s)",
        ),
        (
            "FTO settle time / bound T2",
            f"{fmt(m['fto_settle_time_s'], 's')} / {fmt(m['fto_bound_s'], 's')}",
        ),
        (
            "ESO error RMS / bound zeta1",
            f"{fmt(m['eso_error_rms'], 'm/s^2')} / {fmt(m['eso_error_bound'], 'm/s^2')}",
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
            f"({fmt(m['realtime_factor'], 'x real time', 4)})",
        ),
    ]
    return rows


def cmd_run(args) -> int:
    from safehull.scenario.build import load_scenario
    from safehull.sim.threads import requested_threads

    if not args.foxglove_speed > 0:
        raise UsageError("--foxglove-speed must be > 0")
    try:
        args.threads = requested_threads(args.threads)
    except ValueError as error:
        raise UsageError(str(error).replace("threads = ", "--threads ", 1)) from None

    scenario = load_scenario(
        args.scenario, parse_overrides(args.set), allow_unsafe_start=args.allow_unsafe_start
    )
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    out = Path(args.out) if args.out else Path("runs") / f"{safe_run_name(scenario.name)}-{stamp}"
    chatty = not (args.quiet or args.json)
    if scenario.unsafe_start:
        for line in scenario.unsafe_start[:10]:
            sys.stderr.write(f"warning: outside the guarantee: {line}\n")
    with interrupt_once():
        lock = prepare_output(out, args.force)
        try:
            return run_and_write(scenario, out, args, chatty)
        finally:
            lock.release()


def run_and_write(scenario, out: Path, args, chatty: bool) -> int:
    from safehull.run import shares_periods, simulate
    from safehull.sim.threads import AUTO, held_back, usable_cores

    shared = shares_periods(scenario)
    wanted = held_back(scenario.n_followers) if args.threads == AUTO and shared else 0
    if chatty and wanted:
        sys.stderr.write(f"on one thread: {wanted} would share this run once their loop is "
                         "compiled ('safehull warmup threads', once per install)\n")  # fmt: skip
    asked, cores = args.threads, usable_cores()
    if chatty and shared and asked != AUTO and min(asked, scenario.n_followers) > cores:
        sys.stderr.write(f"{min(asked, scenario.n_followers)} threads on {cores} usable "
                         "core(s): they take turns (the same result, later)\n")  # fmt: skip

    def on_compile():
        if chatty:
            sys.stderr.write("compiling (first run only; 'safehull warmup' compiles every part "
                             "at once, 'safehull warmup threads' the loop of a run on several "
                             "threads) ...\n")  # fmt: skip
            sys.stderr.flush()

    from safehull.run import STREAM_RESULT_BYTES, result_bytes

    streamed = result_bytes(scenario) > STREAM_RESULT_BYTES
    figures = not args.no_figures
    if streamed and chatty:
        sys.stderr.write(
            f"the result ({result_bytes(scenario) / 2**30:.1f} GiB) is streamed to disk as it "
            "runs" + ("; figures are not drawn for a run this large\n" if figures else "\n")
        )
    progress = Progress(chatty and sys.stderr.isatty())
    # Streamed beside the run folder: saving then links the file into it, no copy.
    result = simulate(scenario, progress=progress, on_compile=on_compile, stream=streamed,
                      stream_dir=out.parent, threads=args.threads)  # fmt: skip
    progress.close()
    if result.metrics["status"] == "interrupted":  # Ctrl-C: out quickly, with the samples
        figures = False
        if chatty:
            sys.stderr.write("interrupted: writing the samples so far (no figures: "
                             f"'safehull report {out}' draws them later)\n")  # fmt: skip
    try:
        saved = write_run(result, out, figures=figures and not streamed, force=args.force,
                           report=figures and not streamed and not args.no_report)  # fmt: skip
    except OSError as exc:
        what = exc.strerror or str(exc)
        sys.stderr.write(f"error: cannot write the run to {out}/: {what}; nothing was kept\n")
        return EXIT_INTERNAL
    status = result.metrics["status"]
    if args.json:
        sys.stdout.write(strict_json({"out": str(out), "metrics": result.metrics}, indent=2))
        sys.stdout.write("\n")
    elif not args.quiet:
        print(f"{scenario.name}: {scenario.description}")
        print_table(summary_rows(result.metrics))
        print(
            f"  written to {out}/ (result.h5, metrics.json"
            + ("" if args.no_figures or streamed else ", figures")
            + ("" if args.no_figures or args.no_report or streamed else ", report.html")
            + f") in {saved:.2f} s"
        )
    if not args.quiet:
        for warning in result.metrics.get("warnings", []):
            sys.stderr.write(f"warning: {warning}\n")
    if args.foxglove is not None:  # the run is saved: played back live, then its status
        from safehull.cli.foxglove import serve_run

        serve_run(result, args.foxglove, args.foxglove_speed)
    if status == "interrupted":
        what = "terminated" if args.received_signals else "interrupted"
        when = result.metrics.get("interrupted_at_s", 0.0)
        sys.stderr.write(
            f"{what} at t = {when:.3f} s; the samples until then are in {out}/ "
            "(status = interrupted)\n"
        )
        return EXIT_TERMINATED if args.received_signals else EXIT_INTERRUPTED
    waived = bool(args.allow_unsafe or result.metrics.get("unsafe_allowed"))
    if not (args.quiet and waived):  # which guarantee was lost and when, first
        for loss in result.metrics.get("safety_lost") or []:
            sys.stderr.write(f"{'warning' if waived else 'error'}: {describe_loss(loss)}\n")
    if status == "unsafe":
        if waived:
            return EXIT_OK
        sys.stderr.write(
            f"error: the run lost a safety margin (status = unsafe); results are in {out}/ "
            "(--allow-unsafe or the scenario's safety.allow_unsafe accepts such a run)\n"
        )
        return EXIT_UNSAFE
    if status != "ok":
        sys.stderr.write(
            f"error: the run diverged (non-finite state) at t = "
            f"{result.metrics['diverged_at_s']:.3f} s; results up to then are in "
            f"{out}/\n"
        )
        return EXIT_DIVERGED
    return EXIT_OK


def cmd_list(args) -> int:
    from safehull.config.load import shipped_scenarios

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
    from safehull.scenario.build import load_scenario

    scenario = load_scenario(
        args.file, parse_overrides(args.set), allow_unsafe_start=args.allow_unsafe_start
    )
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
    if scenario.unsafe_start:
        facts["unsafe_start"] = list(scenario.unsafe_start)
    if args.json:
        sys.stdout.write(strict_json({"valid": True, **facts}, indent=2) + "\n")
    else:
        print(f"{args.file}: valid")
        print_table(
            [
                (
                    k,
                    fmt(v)
                    if not isinstance(v, list) or not v or not isinstance(v[0], list)
                    else "; ".join(fmt(r) for r in v),
                )
                for k, v in facts.items()
            ]
        )
    return EXIT_OK


def cmd_schema(args) -> int:
    from safehull.scenario.build import scenario_schema

    json.dump(scenario_schema(), sys.stdout, indent=2)
    sys.stdout.write("\n")
    return EXIT_OK


def add_scenario_commands(sub) -> None:
    """The sub-commands ``run``, ``list``, ``validate``, ``schema``."""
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
    run.add_argument("--no-figures", action="store_true", help="skip the figures and report")
    run.add_argument("--no-report", action="store_true", help="skip the HTML report")
    run.add_argument(
        "--force", action="store_true", help="replace an existing run folder (whole) at --out"
    )
    run.add_argument(
        "--allow-unsafe-start",
        action="store_true",
        help="run a start outside Lemma 2.5's invariant set (reported: outside the guarantee)",
    )
    run.add_argument(
        "--allow-unsafe",
        action="store_true",
        help="exit 0 although the run lost a safety margin (its status stays 'unsafe')",
    )
    run.add_argument("--threads", metavar="N", help="threads sharing each control period's "
                     "laws, or 'auto' (default: $SAFEHULL_THREADS, else auto: the cores for "
                     "teams of 250 followers a thread once 'safehull warmup threads' compiled "
                     "their loop, else 1); the same result, sooner for large teams")  # fmt: skip
    run.add_argument("--quiet", action="store_true", help="print nothing on success")
    run.add_argument("--json", action="store_true", help="print the metrics as JSON")
    add_live_option(run, "when written, play the run back live")
    run.add_argument("--foxglove-speed", type=float, default=1.0, metavar="X",
                     help="--foxglove: run seconds per second")  # fmt: skip
    run.set_defaults(func=cmd_run)

    lst = sub.add_parser("list", help="list the shipped scenarios")
    lst.add_argument("--json", action="store_true", help="names and descriptions as JSON")
    lst.set_defaults(func=cmd_list)

    val = sub.add_parser("validate", help="check a scenario file and print what it implies")
    val.add_argument("file", help="a .toml file or a shipped name")
    val.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                     help="override a scenario key, e.g. time.horizon_s=20")  # fmt: skip
    val.add_argument("--json", action="store_true", help="print what it implies as JSON")
    val.add_argument("--allow-unsafe-start", action="store_true",
                     help="accept a start outside Lemma 2.5's invariant set")  # fmt: skip
    val.set_defaults(func=cmd_validate)

    sch = sub.add_parser("schema", help="print the JSON schema of scenario files")
    sch.set_defaults(func=cmd_schema)
