"""Command line: ``safehull run | list | validate | schema | compare | sweep | fly |
follower | mocap | vehicle-sim``.

Exit status: 0 success, 2 bad input (scenario, paths, options, a result file, a closed
output pipe), 3 the run diverged (non-finite state) or the flight was aborted, 130
interrupted (Ctrl-C; the samples so far are written, status "interrupted"), 143
terminated (SIGTERM), 1 an internal error or a failed write (set SAFEHULL_DEBUG=1 for the
traceback).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import sys
import time
import tomllib
from datetime import datetime
from pathlib import Path

from ._textio import shorten, strict_json
from .output import (  # noqa: F401 - re-exported for the tests and scripts
    RunFolderError,
    _OutputLock,
    _prepare_output,
    _write_run,
    safe_run_name,
)

EXIT_OK, EXIT_INTERNAL, EXIT_INPUT, EXIT_DIVERGED = 0, 1, 2, 3
EXIT_INTERRUPTED, EXIT_TERMINATED = 130, 143


class Terminated(KeyboardInterrupt):
    """SIGTERM, handled like Ctrl-C (partial run kept, nothing half-written left)."""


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
    ]
    for kind in ("wall", "obstacle"):
        if m.get(f"min_{kind}_margin_m") is not None:
            rows.append(
                (
                    f"min {kind} margin",
                    _fmt(m[f"min_{kind}_margin_m"], "m")
                    + f" (follower {m[f'min_{kind}_margin_follower']}, {kind} "
                    + f"{m[f'min_{kind}_margin_{kind}']}, "
                    + f"t = {m[f'min_{kind}_margin_time_s']:.2f} s)",
                )
            )
    rows += [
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
    from .scenario import load_scenario

    scenario = load_scenario(
        args.scenario, _parse_overrides(args.set), allow_unsafe_start=args.allow_unsafe_start
    )
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    out = Path(args.out) if args.out else Path("runs") / f"{safe_run_name(scenario.name)}-{stamp}"
    chatty = not (args.quiet or args.json)
    if scenario.unsafe_start:
        for line in scenario.unsafe_start[:10]:
            sys.stderr.write(f"warning: outside the guarantee: {line}\n")
    lock = _prepare_output(out, args.force)
    try:
        return _run_and_write(scenario, out, args, chatty)
    finally:
        lock.release()


def _run_and_write(scenario, out: Path, args, chatty: bool) -> int:
    from .results import simulate

    def on_compile():
        if chatty:
            sys.stderr.write("compiling (first run only) ...\n")
            sys.stderr.flush()

    from .results import STREAM_RESULT_BYTES, result_bytes

    streamed = result_bytes(scenario) > STREAM_RESULT_BYTES
    figures = not args.no_figures
    if streamed and chatty:
        sys.stderr.write(
            f"the result ({result_bytes(scenario) / 2**30:.1f} GiB) is streamed to disk as it "
            "runs" + ("; figures are not drawn for a run this large\n" if figures else "\n")
        )
    progress = _Progress(chatty and sys.stderr.isatty())
    # Streamed beside the run folder: saving then links the file into it, no copy.
    result = simulate(scenario, progress=progress, on_compile=on_compile, stream=streamed,
                      stream_dir=out.parent)  # fmt: skip
    progress.close()
    try:
        saved = _write_run(result, out, figures=figures and not streamed, force=args.force,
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
        print(f"{scenario.name}: {scenario.config.description}")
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
    if status == "interrupted":
        what = "terminated" if args.received_signals else "interrupted"
        when = result.metrics.get("interrupted_at_s", 0.0)
        sys.stderr.write(
            f"{what} at t = {when:.3f} s; the samples until then are in {out}/ "
            "(status = interrupted)\n"
        )
        return EXIT_TERMINATED if args.received_signals else EXIT_INTERRUPTED
    if status != "ok":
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

    scenario = load_scenario(
        args.file, _parse_overrides(args.set), allow_unsafe_start=args.allow_unsafe_start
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


def _load_runs(directories) -> list:
    """The results of run folders; a folder that is not a readable run is a usage error."""
    from .results import ResultFileError, load_result

    results = []
    for directory in directories:
        try:
            results.append(load_result(directory))
        except ResultFileError as exc:
            raise UsageError(f"cannot read a run: {shorten(exc, 300)}") from None
    return results


def _written(write, runs: str, problem: str, target: str) -> bool:
    """Call ``write()`` for views of loaded runs: contents it cannot use are a usage error
    (``runs: problem (why)``); a failed write is reported on stderr and gives False."""
    from .results import ResultFileError

    try:
        write()
    except (ResultFileError, KeyError, IndexError, ValueError) as exc:
        raise UsageError(f"{runs}: {problem} ({exc})") from None
    except OSError as exc:
        sys.stderr.write(f"error: cannot write {target}: {exc.strerror}\n")
        return False
    return True


def cmd_report(args) -> int:
    from .output import REPORT_FILE, safe_run_name
    from .report import write_report

    if len(args.runs) > 2:
        raise UsageError("report takes one run folder, or two to show side by side")
    results = _load_runs(args.runs)
    if args.out:
        out = Path(args.out)
    elif len(args.runs) == 1:
        out = Path(args.runs[0]) / REPORT_FILE
    else:
        out = Path(args.runs[1]) / f"report-vs-{safe_run_name(Path(args.runs[0]).name)}.html"
    labels = [Path(d).name or r.scenario_name for d, r in zip(args.runs, results, strict=True)]
    if not _written(lambda: write_report(results, out, labels), ", ".join(args.runs),
                    "cannot make a report", f"the report {out}"):  # fmt: skip
        return EXIT_INTERNAL
    print(f"report: {out} ({out.stat().st_size / 1e6:.1f} MB)")
    return EXIT_OK


def cmd_animate(args) -> int:
    from .animate import animate

    (result,) = _load_runs([args.run])
    out = Path(args.out) if args.out else Path(args.run) / "flight.mp4"
    progress = _Progress(not args.quiet and sys.stderr.isatty())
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
    from .figures import save_comparison

    a, b = _load_runs([args.dir_a, args.dir_b])
    out = Path(args.out) if args.out else Path(args.dir_b)
    if not _written(lambda: save_comparison(a, b, out), f"{args.dir_a}, {args.dir_b}",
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
            print(f"  {k:<{width}}  {_fmt(a.metrics.get(k)):>18}  {_fmt(b.metrics.get(k)):>18}")
        print(f"  figures: {out}/compare_*.png|pdf")
    return EXIT_OK


def _print_event(t: float, who: int | None, text: str) -> None:
    """A flight event, as it happens, on stderr (the operator's log)."""
    sys.stderr.write(f"{t:8.3f} s  {'station' if who is None else f'follower {who}':<11} {text}\n")
    sys.stderr.flush()


def _require_station() -> None:
    """The station's optional extra, or one line and exit 2."""
    try:
        from .station.mavlink import require_pymavlink

        require_pymavlink()
    except ImportError as exc:
        raise UsageError(str(exc)) from None


def cmd_fly(args) -> int:
    from .scenario import load_scenario

    _require_station()
    from .station.run import fly
    from .station.station import StationError

    scenario = load_scenario(args.scenario, _parse_overrides(args.set))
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
    if demo_only and not args.demo:
        raise UsageError("--start-on-ground, --signing, --kill-link-at, --kill-state-at, "
                         "--lost-action, --state-messages and --state-rate-hz are for --demo "
                         "(with --vehicles, lost_action is in VEHICLES.toml)")  # fmt: skip
    if not 20.0 <= args.state_rate_hz <= 1000.0:
        raise UsageError("--state-rate-hz must be in [20, 1000]")
    peer_faults = _peer_faults(args)
    if any(peer_faults) and not args.per_vehicle:
        raise UsageError("--peer-delay-ms, --peer-jitter-ms and --peer-loss need --per-vehicle")
    lock = _prepare_output(out, args.force)
    try:
        summary = fly(
            scenario, args.scenario, args.set, args.vehicles, args.demo, out, kill,
            args.setpoint, args.start_on_ground, args.signing,
            on_event=None if args.quiet else _print_event, per_vehicle=args.per_vehicle,
            peer_faults=peer_faults, kill_follower_at=kill_process,
            vehicle_args=["--state-messages", args.state_messages, "--state-rate-hz",
                          str(args.state_rate_hz)], kill_state=kill_state,
            lost_action=args.lost_action,
        )  # fmt: skip
    except StationError as exc:
        raise UsageError(str(exc)) from None
    finally:
        lock.release()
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
                ("min safety margin", _fmt(margin, "m")),
                ("QP infeasible ticks", str(summary["qp_infeasible_steps"])),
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
    return EXIT_OK if summary["status"] == "ok" else EXIT_DIVERGED


def _peer_faults(args) -> tuple[float, float, float]:
    if args.peer_delay_ms < 0 or args.peer_jitter_ms < 0:
        raise UsageError("--peer-delay-ms and --peer-jitter-ms must be >= 0")
    if not 0.0 <= args.peer_loss < 1.0:
        raise UsageError("--peer-loss must be in [0, 1)")
    return args.peer_delay_ms / 1e3, args.peer_jitter_ms / 1e3, args.peer_loss


def cmd_follower(args) -> int:
    from .scenario import load_scenario

    _require_station()
    from .station.run import run_follower
    from .station.station import StationError

    scenario = load_scenario(args.scenario, _parse_overrides(args.set))
    if not 1 <= args.id <= scenario.n_followers:
        raise UsageError(f"--id must be 1..{scenario.n_followers}")
    peer_faults = _peer_faults(args)
    try:
        summary = run_follower(
            scenario, args.vehicles, args.id, args.log_out, peer_faults,
            on_event=None if args.quiet else _print_event,
        )  # fmt: skip
    except StationError as exc:
        raise UsageError(str(exc)) from None
    if args.json:
        sys.stdout.write(strict_json(summary, indent=2) + "\n")
    if summary.get("signal") is not None:
        return EXIT_TERMINATED if summary["signal"] == signal.SIGTERM else EXIT_INTERRUPTED
    return EXIT_OK if summary["status"] == "ok" else EXIT_DIVERGED


def cmd_mocap(args) -> int:
    _require_station()
    from .station.mocap import FileReplay, ResultReplay, forward
    from .station.vehicles import load_vehicles

    if not 1.0 <= args.rate_hz <= 1000.0:
        raise UsageError("--rate-hz must be in [1, 1000]")
    if args.demo:
        return _mocap_demo(args)
    if args.source is None or args.vehicles is None:
        raise UsageError("give SOURCE and --vehicles VEHICLES.toml, or --demo")
    source_path = Path(args.source)
    if source_path.is_dir():
        from .results import load_result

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


def _mocap_demo(args) -> int:
    from .scenario import load_scenario
    from .station.run import mocap_demo

    scenario = load_scenario(args.scenario, _parse_overrides(args.set))
    if scenario.vehicle is None:
        raise UsageError("--demo replays to simulated rigid-body vehicles: use e.g. 'experiment'")
    rows = mocap_demo(scenario, args.scenario, args.set, args.message, args.rate_hz)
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


def cmd_sweep(args) -> int:
    try:
        import pyarrow  # noqa: F401

        if args.workers != 0 or args.scheduler:
            import distributed  # noqa: F401
    except ImportError:
        raise UsageError("sweeps need pyarrow and dask: pip install 'safehull[sweep]'") from None
    from .sweep import print_progress, run_sweep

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
            f"{counts['ok']} ok, {counts['invalid']} invalid, {counts['error']} failed)"
        )
        print(f"  written to {out}/ (metrics.parquet, runs/, sweep_margin.png, "
              "sweep_violation.png, sweep.json)")  # fmt: skip
    return EXIT_OK if counts["rows"] == counts["runs"] else EXIT_DIVERGED


def _add_peer_faults(parser) -> None:
    parser.add_argument(
        "--peer-delay-ms",
        type=float,
        default=0.0,
        help="emulated delay of each follower's messages to its peers",
    )
    parser.add_argument("--peer-jitter-ms", type=float, default=0.0)
    parser.add_argument("--peer-loss", type=float, default=0.0,
                        help="fraction of peer messages lost (each link alone)")  # fmt: skip


def cmd_vehicle_sim(args) -> int:
    from .scenario import load_scenario

    _require_station()
    from .station.run import run_vehicle_sim

    scenario = load_scenario(args.scenario, _parse_overrides(args.set))
    if scenario.vehicle is None:
        raise UsageError(
            "vehicle-sim flies the rigid body: use a scenario with plant = "
            "'rigid_body' (e.g. 'experiment')"
        )
    if not 1 <= args.follower <= scenario.n_followers:
        raise UsageError(f"--follower must be 1..{scenario.n_followers}")
    if not 0.0 <= args.loss < 1.0:
        raise UsageError("--loss must be in [0, 1)")
    if not 20.0 <= args.state_rate_hz <= 1000.0:
        raise UsageError("--state-rate-hz must be in [20, 1000]")
    if args.host not in ("127.0.0.1", "localhost") and not args.allow_remote:
        raise UsageError(f"--host {args.host} is not loopback: add --allow-remote")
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
    )
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="safehull",
        description="Safety-critical containment control of quadrotor teams (ECBF-QP).",
    )
    from . import __version__

    parser.add_argument("--version", action="version", version=f"safehull {__version__}")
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
    val.add_argument("--allow-unsafe-start", action="store_true")
    val.set_defaults(func=cmd_validate)

    sch = sub.add_parser("schema", help="print the JSON schema of scenario files")
    sch.set_defaults(func=cmd_schema)

    cmp_ = sub.add_parser("compare", help="overlay two runs (e.g. nominal vs ECBF)")
    cmp_.add_argument("dir_a")
    cmp_.add_argument("dir_b")
    cmp_.add_argument("--out", help="where to write compare_* figures (default DIR_B)")
    cmp_.add_argument("--json", action="store_true")
    cmp_.set_defaults(func=cmd_compare)

    rep = sub.add_parser("report", help="an interactive HTML report of a run (or two)")
    rep.add_argument("runs", nargs="+", metavar="RUN", help="one run folder, or two side by side")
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
    ani.add_argument("--quiet", action="store_true")
    ani.set_defaults(func=cmd_animate)

    fly = sub.add_parser("fly", help="fly a scenario with PX4 vehicles over MAVLink")
    fly.add_argument("scenario")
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
        help="--demo: cut one vehicle's link at T s (see --kill-follower)",
    )
    fly.add_argument("--kill-follower", type=int, default=1)
    fly.add_argument(
        "--kill-state-at",
        type=float,
        metavar="T",
        help="--demo: one vehicle stops streaming its state at T s",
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
    _add_peer_faults(fly)
    fly.add_argument(
        "--state-messages",
        choices=["local_position", "odometry"],
        default="local_position",
        help="--demo: what the vehicles stream",
    )
    fly.add_argument("--state-rate-hz", type=float, default=50.0,
                     help="--demo: how often the vehicles stream their state")  # fmt: skip
    fly.add_argument("--quiet", action="store_true", help="no event log on stderr")
    fly.add_argument(
        "--start-on-ground", action="store_true", help="--demo: vehicles start below the start"
    )
    fly.add_argument(
        "--signing", action="store_true", help="--demo: sign every message (MAVLink 2)"
    )
    fly.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    fly.add_argument("--out", help="record folder (default runs/fly-<scenario>-<timestamp>)")
    fly.add_argument("--force", action="store_true")
    fly.add_argument("--json", action="store_true")
    fly.set_defaults(func=cmd_fly)

    fo = sub.add_parser("follower", help="one follower's law as its own process (per vehicle)")
    fo.add_argument("scenario")
    fo.add_argument("--vehicles", required=True, help="VEHICLES.toml, with each peer address")
    fo.add_argument("--id", type=int, required=True, help="the follower, 1-based")
    fo.add_argument("--log-out", help="write this follower's flight log (.npz) here")
    _add_peer_faults(fo)
    fo.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    fo.add_argument("--quiet", action="store_true")
    fo.add_argument("--json", action="store_true")
    fo.set_defaults(func=cmd_follower)

    sw = sub.add_parser("sweep", help="many runs over varied scenario keys (Dask, Parquet)")
    sw.add_argument("spec", help="SPEC.toml: the scenario, the grid and/or random draws")
    sw.add_argument("--out", help="the sweep's folder (default runs/sweep-<spec>); resumes")
    sw.add_argument("--workers", type=int, help="Dask worker processes (default: the cores; "
                    "0: here, serially)")  # fmt: skip
    sw.add_argument("--scheduler", help="address of an existing Dask scheduler")
    sw.add_argument("--quiet", action="store_true")
    sw.add_argument("--json", action="store_true")
    sw.set_defaults(func=cmd_sweep)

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
    mo.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    mo.add_argument("--message", choices=["vision", "odometry"], default="vision",
                    help="VISION_POSITION_ESTIMATE or ODOMETRY")  # fmt: skip
    mo.add_argument("--rate-hz", type=float, default=100.0)
    mo.add_argument("--duration", type=float, help="s (default: the source's length)")
    mo.add_argument("--json", action="store_true")
    mo.set_defaults(func=cmd_mocap)

    vs = sub.add_parser("vehicle-sim", help="a simulated PX4 vehicle on UDP (rigid body)")
    vs.add_argument("scenario", help="its vehicle model and start come from this scenario")
    vs.add_argument("--follower", type=int, required=True, help="1-based")
    vs.add_argument("--port", type=int, required=True, help="UDP port it listens on")
    vs.add_argument("--host", default="127.0.0.1")
    vs.add_argument("--allow-remote", action="store_true")
    vs.add_argument("--system-id", type=int)
    vs.add_argument("--delay-ms", type=float, default=0.0)
    vs.add_argument("--jitter-ms", type=float, default=0.0)
    vs.add_argument("--loss", type=float, default=0.0, help="fraction of messages lost")
    vs.add_argument("--kill-link-at", type=float, metavar="T", help="cut the link at T s")
    vs.add_argument("--duration", type=float, default=float("inf"), help="s")
    vs.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    vs.add_argument("--start-on-ground", action="store_true")
    vs.add_argument("--signing-key-hex", help="64 hex digits: accept and send only signed")
    vs.add_argument("--state-rate-hz", type=float, default=50.0, help="state messages, 20-1000")
    vs.add_argument("--state-messages", choices=["local_position", "odometry"],
                    default="local_position")  # fmt: skip
    vs.add_argument("--vision-log", help="write the mocap poses it receives here (.npz)")
    vs.add_argument("--kill-state-at", type=float, metavar="T",
                    help="stop streaming its state at T s (its link stays up)")  # fmt: skip
    vs.set_defaults(func=cmd_vehicle_sim)
    return parser


def main(argv: list[str] | None = None) -> int:
    """The ``safehull`` command. Returns the exit status (see the module docstring)."""
    from .scenario import ScenarioError

    received: list[int] = []

    def terminate(signum, frame):
        received.append(signum)
        raise Terminated()

    previous = signal.getsignal(signal.SIGTERM)
    with contextlib.suppress(ValueError):  # not the main thread: leave SIGTERM alone
        signal.signal(signal.SIGTERM, terminate)
    try:
        args = build_parser().parse_args(argv)
        args.received_signals = received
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
