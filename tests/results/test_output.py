"""Output integrity: the run folder, locks, umask, failed writes, interrupts, strict JSON and
crafted result files."""

from __future__ import annotations

import errno
import json
import os
import signal
import stat
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

import safehull
from safehull import atomic
from safehull.cli.main import main
from safehull.output import OutputLock, safe_run_name
from safehull.results.result import ResultFileError, load_result
from safehull.sim import drive

QUICK = ["--set", "time.horizon_s=0.5", "--no-figures", "--quiet"]


def _strict_load(path):
    def refuse(token):
        raise ValueError(f"non-JSON constant {token}")

    return json.loads(path.read_text(), parse_constant=refuse)


def _leftovers(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


@pytest.mark.parametrize(
    "name, expected",
    [("../../escaped", "escaped"), ("/etc/passwd", "etc-passwd"), ("..", "run"),
     ("a b/c", "a-b-c"), ("ok-name_1.2", "ok-name_1.2")],
)  # fmt: skip
def test_run_names_are_sanitized(name, expected):
    assert safe_run_name(name) == expected


def test_default_folder_stays_under_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["run", "paper-ecbf", "--set", 'name="../../escaped"', *QUICK]) == 0
    made = list((tmp_path / "runs").iterdir())
    assert len(made) == 1 and made[0].name.startswith("escaped-")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["runs"]


def test_used_folder_refused_before_simulating_and_force_replaces_it_whole(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "old-figure.png").write_bytes(b"old")
    t0 = time.perf_counter()
    assert main(["run", "paper-ecbf", "--out", str(out), "--set", "time.horizon_s=100"]) == 2
    assert time.perf_counter() - t0 < 5.0  # refused before a 100 s simulation
    assert "--force" in capsys.readouterr().err
    assert main(["run", "paper-ecbf", "--out", str(out), "--force", *QUICK]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["metrics.json", "result.h5"]
    assert _leftovers(tmp_path) == []


def test_unwritable_output_is_an_input_error_before_simulating(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["run", "paper-ecbf", "--out", str(blocker / "sub"), *QUICK]) == 2
    assert "cannot write there" in capsys.readouterr().err
    assert main(["run", "paper-ecbf", "--out", str(blocker), *QUICK]) == 2
    assert "is not a folder" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]


def test_a_second_run_on_a_locked_folder_is_refused(tmp_path, capsys):
    out = tmp_path / "run"
    lock = OutputLock(out)
    lock.acquire()
    try:
        assert main(["run", "paper-ecbf", "--out", str(out), *QUICK]) == 2
        assert "another run" in capsys.readouterr().err
        assert not out.exists()
    finally:
        lock.release()
    assert main(["run", "paper-ecbf", "--out", str(out), *QUICK]) == 0


@pytest.mark.parametrize("umask", [0o022, 0o077])
def test_files_follow_the_umask(tmp_path, umask):
    old = os.umask(umask)
    try:
        out = tmp_path / "run"
        assert main(["run", "paper-ecbf", "--out", str(out), *QUICK]) == 0
    finally:
        os.umask(old)
    for name in ("result.h5", "metrics.json"):
        assert stat.S_IMODE((out / name).stat().st_mode) == 0o666 & ~umask
    assert stat.S_IMODE(out.stat().st_mode) == 0o777 & ~umask


def test_full_disk_is_one_line_exit_1_and_nothing_left(tmp_path, capsys, monkeypatch):
    def no_space(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(atomic.os, "fsync", no_space)
    out = tmp_path / "run"
    assert main(["run", "paper-ecbf", "--out", str(out), *QUICK]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "No space left on device" in err
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_ctrl_c_keeps_the_samples_so_far(tmp_path, capsys, monkeypatch):
    real = drive.run_steps
    calls = []

    def interrupted_after_three(*args):
        calls.append(args[1])
        if len(calls) == 4:
            raise KeyboardInterrupt
        return real(*args)

    monkeypatch.setattr(drive, "run_steps", interrupted_after_three)
    out = tmp_path / "run"
    code = main(["run", "paper-ecbf", "--out", str(out), "--set", "time.horizon_s=20",
                 "--no-figures", "--quiet"])  # fmt: skip
    assert code == 130
    metrics = _strict_load(out / "metrics.json")
    assert metrics["status"] == "interrupted"
    run = load_result(out)
    reached = calls[2]  # the end step of the last chunk that finished
    assert run["t"][-1] == pytest.approx(metrics["interrupted_at_s"])
    assert run["t"][-1] <= reached * 1e-3 and run["t"].size == (reached - 1) // 10 + 1
    assert _leftovers(tmp_path) == []


def test_the_second_and_third_ctrl_c_are_acknowledged_and_the_fourth_gives_up(capsys):
    from safehull.cli.signals import InterruptOnce

    handler = InterruptOnce()
    with pytest.raises(KeyboardInterrupt):
        handler(signal.SIGINT, None)
    handler(signal.SIGINT, None)
    handler(signal.SIGINT, None)
    err = capsys.readouterr().err
    assert err.count("writing the samples so far") == 2 and "1 more time" in err
    with pytest.raises(KeyboardInterrupt):
        handler(signal.SIGINT, None)


@pytest.mark.parametrize("sig, code, count", [(signal.SIGINT, 130, 1), (signal.SIGTERM, 143, 1),
                                              (signal.SIGINT, 130, 3)])  # fmt: skip
def test_signals_in_a_real_process(tmp_path, sig, code, count):
    """SIGINT or SIGTERM to a running `safehull run`: its exit status, no traceback, the
    samples so far kept and marked. Three Ctrl-C in a row (an impatient user): the first
    interrupts, the others are acknowledged while the samples are written (they used to
    land in a weakref callback: "Exception ignored ... KeyboardInterrupt")."""
    out = tmp_path / "run"
    warm = [
        sys.executable,
        "-m",
        "safehull",
        "run",
        "paper-ecbf",
        "--out",
        str(tmp_path / "w"),
    ]
    subprocess.run([*warm, *QUICK], check=True)
    if count == 1:
        err = _signalled_when_locked(tmp_path, out, sig, code)
    else:
        err = _interrupted_while_simulating(out, count)
    if count > 1:  # ready meant simulating: the samples were being kept
        assert out.exists()
    assert "Traceback" not in err and "Exception ignored" not in err, err
    if out.exists():  # interrupted during the simulation: the samples so far, marked
        assert _strict_load(out / "metrics.json")["status"] == "interrupted"
        assert load_result(out)["t"].size > 0
    assert _leftovers(tmp_path) == []


RUN_LONG = ["-m", "safehull", "run", "paper-ecbf", "--set", "time.horizon_s=20000",
            "--no-figures"]  # fmt: skip


def _default_sigint():
    # As from a terminal: a launcher without job control (`cmd &` in a script, nohup)
    # leaves SIGINT ignored in its children, and Python then keeps it ignored.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _signalled_when_locked(tmp_path, out, sig, code: int) -> str:
    """One signal once the run holds its folder's lock (its handlers are installed by then:
    an event, not a guess at start-up time, which raced start-up on a busy machine)."""
    proc = subprocess.Popen(
        [sys.executable, *RUN_LONG, "--quiet", "--out", str(out)],
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=_default_sigint,
    )
    lock = tmp_path / ".run.lock"
    deadline = time.monotonic() + 120.0
    while not lock.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert lock.exists(), "the run never took its folder's lock"
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == code, err
    return err


def _interrupted_while_simulating(out, count: int) -> str:
    """``count`` Ctrl-C in a row once the run's progress bar shows on its terminal (a pty):
    the engine is running."""
    import pty

    master, slave = pty.openpty()
    proc = subprocess.Popen(
        [sys.executable, *RUN_LONG, "--out", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=slave,
        preexec_fn=_default_sigint,
    )
    os.close(slave)
    text = b""
    while b"%" not in text:  # the bar: the first chunks are done
        chunk = os.read(master, 4096)
        assert chunk, text
        text += chunk
    proc.send_signal(signal.SIGINT)
    # Signals during compiled code coalesce into one: the impatient ones follow once the
    # run says it is writing (an event on its terminal).
    while b"writing the samples" not in text:
        chunk = os.read(master, 4096)
        assert chunk, text
        text += chunk
    for _ in range(count - 1):
        proc.send_signal(signal.SIGINT)
        time.sleep(0.02)
    while True:
        try:
            chunk = os.read(master, 4096)
        except OSError:  # EIO: the child closed its side
            break
        if not chunk:
            break
        text += chunk
    os.close(master)
    # 130, or killed by the SIGINT itself when one came as the interpreter was exiting
    # (after the samples were written; a shell reports both as 130)
    assert proc.wait(timeout=120) in (130, -signal.SIGINT), text
    return text.decode(errors="replace")


def test_divergence_gives_strict_json_with_the_reason(tmp_path, capsys):
    """High gains sampled at 10 Hz overflow the state (as in test_simulation)."""
    out = tmp_path / "run"
    unstable = ["time.control_dt_s=0.1", "time.log_dt_s=0.1", "observers.eso_bandwidth=1.0",
                "nominal.k3=40.0", "nominal.k4=40.0", "time.horizon_s=60.0"]  # fmt: skip
    args = ["run", "paper-nominal", "--out", str(out), "--no-figures", "--json"]
    for item in unstable:
        args += ["--set", item]
    assert main(args) == 3
    printed = json.loads(capsys.readouterr().out, parse_constant=lambda c: 1 / 0)
    metrics = _strict_load(out / "metrics.json")
    assert printed["metrics"] == metrics
    assert metrics["status"] == "diverged" and 1.0 < metrics["diverged_at_s"] < 60.0
    assert metrics["null_metrics"] and "non-finite" in metrics["status_reason"]
    for key in metrics["null_metrics"]:
        value = metrics[key]
        assert value is None or None in value


def _crafted(path, shape, n_followers=3):
    with h5py.File(path, "w") as f:
        f.attrs["scenario_name"] = "crafted"
        f.attrs["scenario_toml"] = ""
        f.attrs["metrics_json"] = "{}"
        f.attrs["params_json"] = json.dumps({"n_followers": n_followers, "n_leaders": 3})
        f.create_dataset("t", data=np.zeros(4))
        f.create_dataset("x", shape=shape, dtype="f8", chunks=(1, 1, 3), compression="gzip")


def test_crafted_result_files_are_refused_before_allocating(tmp_path, capsys):
    run = tmp_path / "crafted"
    run.mkdir()
    _crafted(run / "result.h5", (10**9, 3, 3))
    assert (run / "result.h5").stat().st_size < 100_000
    with pytest.raises(ResultFileError, match="shape"):
        load_result(run)
    good = tmp_path / "good"
    assert main(["run", "paper-ecbf", "--out", str(good), *QUICK]) == 0
    assert main(["compare", str(good), str(run), "--out", str(tmp_path / "cmp")]) == 2
    assert "crafted" in capsys.readouterr().err
    (run / "result.h5").write_bytes(b"\x89HDF\r\n" + b"\0" * 266)
    assert main(["compare", str(good), str(run)]) == 2
    _crafted(run / "result.h5", (4, 3, 3))
    assert load_result(run)["x"].shape == (4, 3, 3)  # consistent: read, lazily


def test_a_result_of_the_per_pair_log_format_is_refused_with_the_way_out(tmp_path):
    run = tmp_path / "old"
    run.mkdir()
    _crafted(run / "result.h5", (4, 3, 3))
    with h5py.File(run / "result.h5", "a") as f:
        f.create_dataset("margin", data=np.zeros((4, 3)))
    with pytest.raises(ResultFileError, match="per-pair 'margin' log.*re-run"):
        load_result(run)


def test_links_and_damaged_object_headers_are_refused_as_unreadable(tmp_path, capsys):
    """A result file holds no link (an external link to a missing file read as KeyError,
    an internal error), and a byte flipped in a dataset's object header (h5py: KeyError,
    'bad object header version number') is a ResultFileError: exit 2 through compare."""
    import shutil

    good = tmp_path / "good"
    assert main(["run", "paper-ecbf", "--out", str(good), *QUICK]) == 0
    linked, damaged = tmp_path / "linked", tmp_path / "damaged"
    shutil.copytree(good, linked)
    with h5py.File(linked / "result.h5", "a") as f:
        del f["x"]
        f["x"] = h5py.ExternalLink("missing.h5", "/x")
    with pytest.raises(ResultFileError, match="'x' is a link"):
        load_result(linked)
    shutil.copytree(good, damaged)
    with h5py.File(damaged / "result.h5", "r") as f:
        header = h5py.h5o.get_info(f["x"].id).addr
    data = bytearray((damaged / "result.h5").read_bytes())
    assert data[header] in (1, 2)  # the object header's version byte
    data[header] = 0x7F
    (damaged / "result.h5").write_bytes(bytes(data))
    with pytest.raises(ResultFileError, match="not a readable HDF5 result"):
        load_result(damaged)
    capsys.readouterr()
    for run in (linked, damaged):
        assert main(["compare", str(good), str(run), "--out", str(tmp_path / run.name)]) == 2
        err = capsys.readouterr().err
        assert "cannot read a run" in err and "internal error" not in err


def test_load_is_lazy(tmp_path):
    out = tmp_path / "run"
    safehull.simulate(safehull.load_scenario("paper-ecbf", {"time.horizon_s": 0.5})).save(out)
    loaded = load_result(out)
    assert not loaded.arrays._cache
    assert loaded["x"].shape[1:] == (3, 3) and list(loaded.arrays._cache) == ["x"]
