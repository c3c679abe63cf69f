"""Starting the processes a demo flight needs: free loopback ports, simulated vehicles
(safehull vehicle-sim) as subprocesses, their output relayed, stopped at the end."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time

from safehull._numba_cache import has_cached_function


def free_udp_ports(count: int) -> list[int]:
    """Loopback UDP ports free right now (the OS picks them)."""
    sockets, ports = [], []
    for _ in range(count):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        sockets.append(s)
        ports.append(s.getsockname()[1])
    for s in sockets:
        s.close()
    return ports


def start_simulated_vehicles(
    scenario_arg: str,
    overrides: list[str],
    ports: list[int],
    kill_link: dict[int, float] | None = None,
    duration_s: float = 600.0,
    extra: list[str] = (),
    each: list[list[str]] | None = None,
) -> list[subprocess.Popen]:
    """One ``safehull vehicle-sim`` process per follower, listening on ``ports`` (with
    ``extra`` arguments, and ``each[i]`` for vehicle i); returns once each has said it is
    ready (its compiled model loaded)."""
    commands = []
    for i, port in enumerate(ports):
        cmd = [
            sys.executable,
            "-m",
            "safehull",
            "vehicle-sim",
            scenario_arg,
            "--follower",
            str(i + 1),
            "--port",
            str(port),
            "--duration",
            str(duration_s),
        ]
        for item in overrides:
            cmd += ["--set", item]
        cmd += list(extra) + (list(each[i]) if each else [])
        if kill_link and (i + 1) in kill_link:
            cmd += ["--kill-link-at", str(kill_link[i + 1])]
        commands.append(cmd)
    procs: list[subprocess.Popen] = []
    deadline = time.monotonic() + 120.0
    # With nothing compiled yet, the first vehicle compiles its model alone and the others
    # load it from the cache: N processes compiling the same code at once on a small
    # machine would take N times as long (and each its share of the deadline).
    first = 1 if not has_cached_function("vehicle_model", "fly_steps") else len(commands)
    for batch in (commands[:first], commands[first:]):
        started = len(procs)
        for cmd in batch:
            procs.append(subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                          text=True, env=dict(os.environ)))  # fmt: skip
        for i in range(started, len(procs)):
            _wait_ready(procs, i, deadline)
    return procs


def _wait_ready(procs: list[subprocess.Popen], i: int, deadline: float) -> None:
    """Vehicle i's "ready" line (it blocks on the pipe: readiness is the event), or all
    vehicles killed and an error."""
    proc = procs[i]
    line = proc.stdout.readline() if time.monotonic() < deadline else ""
    if "ready" not in line:
        for p in procs:
            p.kill()
        err = proc.stderr.read()[-500:] if proc.poll() is not None else ""
        raise RuntimeError(f"simulated vehicle {i + 1} did not start: {line.strip()} {err}")


def stop(procs: list[subprocess.Popen]) -> None:
    for proc in procs:
        if proc.poll() is None:
            proc.terminate()
    for proc in procs:
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()


def proc_tail(proc) -> str:
    return " | ".join(line.strip() for line in proc.tail[-3:])[-400:]


def relay_events(proc, on_event) -> None:
    """Pass a follower process's operator log on (when the flight prints events), note
    when its mission started (for ``kill_follower_at``), keep its last lines."""
    for line in proc.stderr:
        if proc.started is None and "mission start" in line:
            proc.started = time.monotonic()
        proc.tail = (proc.tail + [line])[-20:]
        if on_event is not None:
            sys.stderr.write(f"[F{proc.follower}] {line}")
            sys.stderr.flush()
