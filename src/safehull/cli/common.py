"""What every command shares: exit codes, the usage error, --set overrides, the progress bar,
numbers and tables for a terminal, the event line of a flight."""

from __future__ import annotations

import sys
import time
import tomllib

from safehull.metrics.infeasibility import describe_conflict

EXIT_OK, EXIT_INTERNAL, EXIT_INPUT, EXIT_DIVERGED, EXIT_UNSAFE = 0, 1, 2, 3, 4


EXIT_INTERRUPTED, EXIT_TERMINATED = 130, 143


class UsageError(Exception):
    """Bad command-line input: reported as one line, exit status 2."""


def parse_overrides(items: list[str]) -> dict:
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


class Progress:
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


#: A per-follower list longer than this is summarized (its smallest and largest, and who).
LIST_SHOWN = 8


def fmt(value, unit: str = "", digits: int = 3) -> str:
    if value is None:
        return "-"
    if isinstance(value, list) and len(value) > LIST_SHOWN:
        return _extremes(value, digits) + (f" {unit}" if unit else "")
    if isinstance(value, list):
        return ", ".join(fmt(v, "", digits) for v in value) + (f" {unit}" if unit else "")
    if isinstance(value, float):
        return f"{value:.{digits}g}" + (f" {unit}" if unit else "")
    return f"{value}" + (f" {unit}" if unit else "")


def _extremes(values: list, digits: int) -> str:
    """'min 0.01 (follower 3), max 0.2 (follower 17) of 1000': a large team's list."""
    import math

    known = [(v, i + 1) for i, v in enumerate(values)
             if isinstance(v, int | float) and math.isfinite(v)]  # fmt: skip
    if not known:
        return f"- (none of {len(values)} finite)"
    (low, who_low), (high, who_high) = min(known), max(known)
    return (f"min {fmt(low, '', digits)} (follower {who_low}), max {fmt(high, '', digits)} "
            f"(follower {who_high}) of {len(values)}")  # fmt: skip


def numbered(items: list, shown: int = 12) -> str:
    """'1, 2, 6, ... (32)': a list of follower numbers, the first ``shown`` of them."""
    head = ", ".join(map(str, items[:shown]))
    return head if len(items) <= shown else f"{head}, ... ({len(items)} in all)"


def print_table(rows: list[tuple[str, str]], stream=None) -> None:
    stream = stream or sys.stdout
    width = max(len(k) for k, _ in rows)
    for key, value in rows:
        stream.write(f"  {key:<{width}}  {value}\n")


def print_event(t: float, who: int | None, text: str) -> None:
    """A flight event, as it happens, on stderr (the operator's log)."""
    sys.stderr.write(f"{t:8.3f} s  {'station' if who is None else f'follower {who}':<11} {text}\n")
    sys.stderr.flush()


#: What the commands compile on first use: (cache module, function, what it is).
COMPILED_CODE = {
    "law": ("follower", "compiled_follower_law", "the follower law"),
    "vehicle": ("vehicle_model", "fly_steps", "the simulated vehicle's model"),
    "simulator": ("loop", "run_steps", "the simulator"),
    "threads": ("crew", "run_steps_crewed", "the simulator on several threads"),
}


def compile_notice(parts, quiet: bool = False) -> None:
    """One line on stderr naming what of ``parts`` (COMPILED_CODE keys) is not compiled
    yet: a first flight or sweep spends minutes compiling before it shows anything."""
    from safehull._numba_cache import has_cached_function

    code = COMPILED_CODE
    missing = [code[p][2] for p in parts if not has_cached_function(*code[p][:2])]
    if missing and not quiet:
        sys.stderr.write(f"compiling {', '.join(missing)} (first run only, 1-2 min each on 2 "
                         "cores; later runs load them from the cache; 'safehull warmup' "
                         "compiles every part at once) ...\n")  # fmt: skip
        sys.stderr.flush()


def require_station() -> None:
    """The station's optional extra, or one line and exit 2."""
    try:
        from safehull.station.mavlink import require_pymavlink

        require_pymavlink()
    except ImportError as exc:
        raise UsageError(str(exc)) from None


def peer_fault_options(args) -> tuple[float, float, float]:
    if args.peer_delay_ms < 0 or args.peer_jitter_ms < 0:
        raise UsageError("--peer-delay-ms and --peer-jitter-ms must be >= 0")
    if not 0.0 <= args.peer_loss < 1.0:
        raise UsageError("--peer-loss must be in [0, 1)")
    return args.peer_delay_ms / 1e3, args.peer_jitter_ms / 1e3, args.peer_loss


def add_peer_faults(parser) -> None:
    parser.add_argument(
        "--peer-delay-ms",
        type=float,
        default=0.0,
        help="emulated delay of each follower's messages to its peers",
    )
    parser.add_argument("--peer-jitter-ms", type=float, default=0.0,
                        help="emulated jitter of each peer message's delay")  # fmt: skip
    parser.add_argument("--peer-loss", type=float, default=0.0,
                        help="fraction of peer messages lost (each link alone)")  # fmt: skip


def infeasible_rows(m: dict) -> list[tuple[str, str]]:
    """The summary row of a run's or a flight's infeasible periods and the first one's
    conflict (safehull.sim.infeasibility)."""
    periods = m.get("infeasible_periods")
    if not periods:
        return []
    events = m.get("infeasible_events") or []
    first = f"; first: {describe_conflict(events[0])}" if events else ""
    return [("infeasible periods", f"{periods}{first}")]
