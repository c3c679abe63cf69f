"""The motion-capture forwarder: pose files checked line by line, and
poses arriving at a (simulated) vehicle in the frames PX4's EKF2 fuses."""

from __future__ import annotations

import subprocess
import sys
import time
from types import SimpleNamespace

import numpy as np
import pytest

from safehull.config.errors import ScenarioError
from safehull.geometry import quat_wxyz_from_matrix

pytest.importorskip("pymavlink")

from safehull.station import mavlink as ml  # noqa: E402
from safehull.station.mocap import FileReplay, forward  # noqa: E402
from safehull.station.vehicles import demo_vehicles, parse_vehicles  # noqa: E402


def _rotation(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    from safehull.geometry import matrix_from_quat_wxyz

    return matrix_from_quat_wxyz(q)


def test_vision_message_fields_round_trip_the_pose(rng):
    for _ in range(200):
        x, R = rng.normal(scale=3.0, size=3), _rotation(rng)
        n, e, d, roll, pitch, yaw = ml.vision_fields(x, R)
        msg = SimpleNamespace(x=n, y=e, z=d, roll=roll, pitch=pitch, yaw=yaw)
        x_back, R_back = ml.pose_from_vision(msg)
        np.testing.assert_allclose(x_back, x, atol=1e-12)
        np.testing.assert_allclose(R_back, R, atol=1e-9)
    # a known pose: 1 m north-east-up of the origin, level, nose east (ENU yaw 0)
    n, e, d, roll, pitch, yaw = ml.vision_fields([1.0, 2.0, 3.0], np.eye(3))
    assert (n, e, d) == (2.0, 1.0, -3.0) and abs(roll) < 1e-15 and abs(pitch) < 1e-15
    assert yaw == pytest.approx(np.pi / 2)  # east is +90 deg in NED


def _write_poses(path, rng, followers=(1,), duration=1.5, rate=120.0):
    t = np.arange(0.0, duration, 1.0 / rate)
    rows, truth = [], {}
    for f in followers:
        R = [_rotation(rng) for _ in t]
        x = np.column_stack([np.cos(t) + f, np.sin(t), 1.0 + 0.2 * t])
        truth[f] = (t, x, np.array(R))
        for k in range(len(t)):
            q = quat_wxyz_from_matrix(R[k])
            rows.append(",".join(repr(float(v)) for v in (t[k], f, *x[k], *q)))
    path.write_text("t,follower,x,y,z,qw,qx,qy,qz\n" + "\n".join(rows) + "\n")
    return truth


def test_a_pose_file_is_checked_line_by_line(tmp_path, rng):
    bad = tmp_path / "bad.csv"
    bad.write_text(
        "t,follower,x,y,z,qw,qx,qy,qz\n"
        "0.0,1,0,0,1,1,0,0,0\n"
        "0.1,1,0,0,1,2,0,0,0\n"  # not a unit quaternion
        "0.2,0,0,0,1,1,0,0,0\n"  # follower 0
        "-0.05,1,0,0,1,1,0,0,0\n"  # time goes back
        "0.3,1,nan,0,1,1,0,0,0\n"
        "0.4,1,0,0\n"
        "0.5,1,a,0,1,1,0,0,0\n"
    )
    with pytest.raises(ScenarioError) as err:
        FileReplay.from_csv(bad)
    where = [key for key, _ in err.value.problems]
    assert where == ["line 3", "line 4", "line 5", "line 6", "line 7", "line 8"]
    header = tmp_path / "header.csv"
    header.write_text("time,id,x,y,z\n")
    with pytest.raises(ScenarioError, match="header"):
        FileReplay.from_csv(header)
    good = tmp_path / "good.csv"
    truth = _write_poses(good, rng, followers=(1, 2))
    replay = FileReplay.from_csv(good)
    t, x, R = truth[2]
    sample, xs, Rs = replay.latest(t[10] + 0.5 * (t[11] - t[10]))[2]  # between samples
    assert sample == t[10]
    np.testing.assert_array_equal(xs, x[10])
    np.testing.assert_allclose(Rs, R[10], atol=1e-12)
    assert replay.latest(-0.1) == {}


@pytest.mark.flight
@pytest.mark.parametrize("message", ["vision", "odometry"])
def test_forwarded_poses_arrive_as_recorded(tmp_path, rng, message):
    """A recorded file replayed to a simulated vehicle: every pose it receives is the
    file's pose of that sample time (to the float32 of the wire), none twice."""
    from safehull.station.launch import free_udp_ports

    poses = tmp_path / "poses.csv"
    truth = _write_poses(poses, rng)
    (port,) = free_udp_ports(1)
    log = tmp_path / "vision.npz"
    sim = subprocess.Popen(
        [sys.executable, "-m", "safehull", "vehicle-sim", "experiment", "--follower", "1",
         "--port", str(port), "--duration", "30", "--vision-log", str(log)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert "ready" in sim.stdout.readline()
        vehicles = parse_vehicles(demo_vehicles([port]), 1)
        sent = forward(FileReplay.from_csv(poses), vehicles, message, rate_hz=200.0)
        time.sleep(0.2)
    finally:
        sim.terminate()
        sim.wait(timeout=10)
    t, x, R = truth[1]
    assert sent[1] >= 0.9 * len(t)  # a 200 Hz reader of a 120 Hz file sends nearly all
    got = np.load(log)
    assert len(got["t"]) == sent[1] and len(np.unique(got["t"])) == len(got["t"])
    k = np.searchsorted(t, got["t"] - 5e-6)  # samples 8.3 ms apart, stamps to 1 us
    np.testing.assert_allclose(got["t"], t[k], atol=1e-6)  # microsecond timestamps
    np.testing.assert_allclose(got["x"], x[k], atol=1e-5)
    np.testing.assert_allclose(got["R"], R[k], atol=1e-5)


@pytest.mark.flight
def test_the_demo_replays_a_simulated_run_to_every_vehicle(capsys):
    """`safehull mocap --demo`: the simulator's run to three simulated vehicles; each keeps
    exactly the poses sent, equal to the run's to the float32 of the wire."""
    import json

    from safehull.cli.main import main

    assert main(["mocap", "--demo", "--set", "time.horizon_s=2", "--message", "odometry",
                 "--json"]) == 0  # fmt: skip
    report = json.loads(capsys.readouterr().out)
    assert report["ok"] and len(report["followers"]) == 3
    for row in report["followers"].values():
        assert row["received"] == row["sent"] >= 150
        assert row["max_position_error_m"] < 1e-5 and row["max_attitude_error"] < 1e-5
    # --duration holds for the demo too (it was ignored: the whole run was replayed)
    assert main(["mocap", "--demo", "--set", "time.horizon_s=2", "--duration", "0.5",
                 "--json"]) == 0  # fmt: skip
    report = json.loads(capsys.readouterr().out)
    assert all(0 < row["sent"] <= 51 for row in report["followers"].values()), report
