"""``safehull warmup``: everything the commands compile, compiled now, one process per core.

A first ``run``, ``fly`` or ``sweep`` spends minutes compiling before it shows anything (numba
caches the machine code on disk, per safehull version: once per install). This pays for all of
it at once, the parts side by side: on two cores the simulator's loop on one, the simulated
vehicle's model and then the follower law on the other (the law once the simulator has
compiled the law's shared block, :data:`SHARED_WITH_SIMULATOR`), so the whole takes about as
long as the simulator alone. A part already compiled is not compiled again; a part whose optional
extra is missing (the law and the vehicle need ``pymavlink``) is skipped with a word.
"""

from __future__ import annotations

import contextlib
import io
import sys
import time

from safehull._numba_cache import FOLLOWER_LAW, SHARED_POLL_S
from safehull.cli.common import COMPILED_CODE, EXIT_INTERNAL, EXIT_OK, UsageError

#: What a bare ``safehull warmup`` compiles, longest first: with fewer cores than parts, the
#: short ones share the last core.
PARTS = ("simulator", "law", "vehicle")
#: Compiled when named: the loop of a run on several threads (a large team's automatic
#: choice, sim.threads), a second compilation longer than the simulator's that the
#: paper's cases never need; on two cores it would lengthen a first install's warmup by
#: half or more.
ON_REQUEST = ("threads",)
#: The blocks a part shares with the simulator's loop (each compiled once and inlined by
#: LLVM into every compiled caller: docs/design.md, decision 38), as the (module, function)
#: of their cache entries. Beside the simulator such a part starts once the simulator's
#: process has written them (the law: about half-way through its compilation) and loads
#: them, instead of compiling the same law a second time on the other core. Not the
#: threads' loop: it is longer than what is left of the simulator's once the shared blocks
#: are written, so waiting would lengthen the whole.
SHARED_WITH_SIMULATOR = {"law": (FOLLOWER_LAW,)}


def compile_part(part: str) -> float:
    """Compile (or load) one of :data:`PARTS` in this process; returns the seconds it took.

    The simulator: a 0.1 s run of paper-ecbf (the loop is one compilation for every plant
    and scenario). The law: the station's dry tick of the experiment, as before a flight.
    The vehicle: ``safehull vehicle-sim``'s start, flying for no time. The threads: the same
    run of paper-ecbf on two threads (sim.crew; one compilation serves any number). The
    simulator, the threads and the law compile under the same cache-folder lock as the
    commands that would compile them, so a command started meanwhile waits and loads them
    instead of compiling them a second time (the vehicle's model has no lock: its few
    seconds are not worth one).
    """
    from safehull.scenario.build import load_scenario

    began = time.perf_counter()
    if part == "simulator":
        from safehull.run import simulate

        simulate(load_scenario("paper-ecbf", {"time.horizon_s": 0.1}), threads=1)
    elif part == "threads":
        from safehull.run import simulate

        simulate(load_scenario("paper-ecbf", {"time.horizon_s": 0.1}), threads=2)
    elif part == "law":
        from safehull.station.launch import free_udp_ports
        from safehull.station.station import GroundStation
        from safehull.station.vehicles import demo_vehicles, parse_vehicles

        scenario = load_scenario("experiment")
        n = scenario.n_followers
        station = GroundStation(scenario, parse_vehicles(demo_vehicles(free_udp_ports(n)), n))
        try:
            station.warm_up()
        finally:
            station.close()
    elif part == "vehicle":
        from safehull.station.launch import free_udp_ports
        from safehull.station.run import run_vehicle_sim

        with contextlib.redirect_stdout(io.StringIO()):  # its "ready" line is for a station
            run_vehicle_sim(load_scenario("experiment"), 1, free_udp_ports(1)[0], duration_s=0.0)
    else:
        raise ValueError(
            f"no compiled part {part!r}; the parts are {', '.join(PARTS + ON_REQUEST)}"
        )
    return time.perf_counter() - began


def _missing_extra(part: str) -> str | None:
    """Why ``part`` cannot be compiled here (its optional extra absent), or None."""
    if part in ("law", "vehicle"):
        try:
            import pymavlink  # noqa: F401
        except ImportError:
            return "needs pymavlink: pip install 'safehull[mavlink]'"
    return None


def warm_up(parts=PARTS, workers: int | None = None, say=print) -> dict[str, float | str]:
    """Compile ``parts`` (of :data:`PARTS`) in up to ``workers`` processes (default: the
    cores); returns each part's seconds, or why it was skipped ("cached", a missing extra).
    Raises RuntimeError naming the part whose compilation failed."""
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    from safehull._numba_cache import has_cached_function
    from safehull.sim.threads import usable_cores

    outcome: dict[str, float | str] = {}
    todo = []
    for part in parts:
        module, function, what = COMPILED_CODE[part]
        why = _missing_extra(part)
        if why is not None:
            outcome[part] = why
            say(f"  {what}: skipped ({why})")
        elif has_cached_function(module, function):
            outcome[part] = "cached"
            say(f"  {what}: compiled already")
        else:
            todo.append(part)
    if not todo:
        return outcome
    workers = max(1, min(len(todo), workers or usable_cores()))
    names = ", ".join(COMPILED_CODE[p][2] for p in todo)
    say(f"compiling {names} in {workers} process{'es' if workers > 1 else ''} "
        "(once per install; minutes on a small machine) ...")  # fmt: skip
    # spawn: a fresh interpreter per part (a forked one would inherit this one's numba state)
    with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
        futures = {}
        waiting = [p for p in todo if p in SHARED_WITH_SIMULATOR and "simulator" in todo]
        for part in sorted(todo, key=lambda p: p in waiting):  # the waiting ones last
            if part in waiting:
                _await_shared(SHARED_WITH_SIMULATOR[part], futures["simulator"],
                              has_cached_function)  # fmt: skip
            futures[part] = pool.submit(compile_part, part)
        for part in todo:
            future = futures[part]
            what = COMPILED_CODE[part][2]
            try:
                outcome[part] = seconds = future.result()
            except Exception as exc:  # noqa: BLE001 - said with the part's name, then raised
                raise RuntimeError(f"compiling {what} failed: {type(exc).__name__}: {exc}") from exc
            say(f"  {what}: {seconds:.0f} s")
    return outcome


def _await_shared(blocks, simulator, has_cached_function) -> None:
    """Until every (module, function) of ``blocks`` is on disk or the simulator's future
    is done (compiled, or failed: the part then compiles them itself). On the future, not
    on the compile lock (``_numba_cache.await_shared``): the simulator's process, just
    submitted, may not hold its lock yet."""
    from concurrent.futures import wait

    while not simulator.done() and not all(has_cached_function(*b) for b in blocks):
        wait([simulator], timeout=SHARED_POLL_S)


def cmd_warmup(args) -> int:
    from safehull._numba_cache import cache_dir

    unknown = [part for part in args.parts if part not in PARTS + ON_REQUEST]
    if unknown:
        raise UsageError(f"no part {', '.join(unknown)}: the parts are "
                         f"{', '.join(PARTS + ON_REQUEST)}")  # fmt: skip
    if args.workers is not None and args.workers < 1:
        raise UsageError("--workers must be at least 1")
    began = time.perf_counter()
    try:
        warm_up(args.parts or PARTS, args.workers, say=lambda text: print(text, flush=True))
    except RuntimeError as exc:
        sys.stderr.write(f"safehull warmup: {exc}\n")
        return EXIT_INTERNAL
    print(f"ready in {time.perf_counter() - began:.0f} s: later commands load the compiled "
          f"code from {cache_dir()}")  # fmt: skip
    return EXIT_OK


def add_warmup_command(sub) -> None:
    wu = sub.add_parser("warmup", help="compile everything once now, one process per core")
    wu.add_argument("parts", nargs="*", metavar="PART",
                    help=f"only these ({', '.join(PARTS + ON_REQUEST)}; default: "
                         f"{', '.join(PARTS)})")  # fmt: skip
    wu.add_argument("--workers", type=int, help="processes (default: the cores)")
    wu.set_defaults(func=cmd_warmup)
