"""Motion capture to the vehicles: ``safehull mocap SOURCE --vehicles VEHICLES.toml``.

In the paper's experiment the vehicles know where they are from a motion-capture system:
each Pixhawk's EKF2 fuses the external pose (PX4: ``EKF2_EV_CTRL``, ``EKF2_HGT_REF`` =
vision) and streams its estimate back, which the station reads. This forwarder sends each
vehicle its own pose from a :class:`PoseSource`, as

- ``VISION_POSITION_ESTIMATE``: position NED, ZYX Euler angles of the FRD body in NED, or
- ``ODOMETRY``: frame_id MAV_FRAME_LOCAL_NED, the quaternion, velocity unknown (NaN, which
  EKF2 ignores),

timestamped with the pose's own sample time, at most once per new sample.

A pose source is anything with ``latest(t)`` and ``duration_s`` (see :class:`PoseSource`):

- :class:`FileReplay`: a recorded CSV (``t,follower,x,y,z,qw,qx,qy,qz``: seconds, the
  1-based follower, position ENU in m, the unit quaternion of the body FLU to ENU); the
  tested implementation;
- :class:`ResultReplay`: a simulation's (or flight's) result.h5, i.e. the simulator;
- a real mocap SDK: wrap its client so that ``latest`` returns the newest frame of each
  rigid body mapped to a follower, converted to ENU z-up and FLU bodies (a Y-up mocap
  frame is x_enu = (x, -z, y) for its (x, y, z)); keep the SDK's callback thread apart and
  hand ``latest`` a copy under a lock.
"""

from __future__ import annotations

import csv
import time
from pathlib import Path
from typing import Protocol

import numpy as np

from safehull.config.errors import ScenarioError
from safehull.geometry import matrix_from_quat_wxyz
from safehull.station import mavlink as ml

#: MAVLink component id of a visual-inertial odometry source (MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY).
MOCAP_COMPONENT = 197
_COLUMNS = ("t", "follower", "x", "y", "z", "qw", "qx", "qy", "qz")


class PoseSource(Protocol):
    """What the forwarder reads."""

    duration_s: float  # how long it has poses for (inf for a live system), s

    def latest(self, t: float) -> dict[int, tuple[float, np.ndarray, np.ndarray]]:
        """follower (1-based) -> (sample time s, x (3,) ENU m, R (3, 3) body FLU to ENU)
        of the newest sample at or before t (s since the source started)."""


class _Samples:
    """Per-follower sample series, answering ``latest`` by bisection."""

    def __init__(self, series: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]):
        self.series = series
        self.duration_s = max((float(s[0][-1]) for s in series.values()), default=0.0)

    def latest(self, t):
        out = {}
        for follower, (times, x, R) in self.series.items():
            k = int(np.searchsorted(times, t, side="right")) - 1
            if k >= 0:
                out[follower] = (float(times[k]), x[k], R[k])
        return out


class FileReplay(_Samples):
    """A recorded pose file replayed on its own clock (see the module docstring)."""

    @classmethod
    def from_csv(cls, path: str | Path) -> FileReplay:
        """Read and check a pose CSV.

        Raises
        ------
        ScenarioError
            One ``(line N, reason)`` per problem (at most 20).
        """
        problems: list[tuple[str, str]] = []
        rows: dict[int, list] = {}
        try:
            with open(path, newline="", encoding="utf-8") as f:
                reader = csv.reader(f)
                header = [h.strip() for h in next(reader, [])]
                if tuple(header) != _COLUMNS:
                    raise ScenarioError([("line 1", f"header must be {','.join(_COLUMNS)}")],
                                        str(path))  # fmt: skip
                for number, row in enumerate(reader, start=2):
                    if not row or not "".join(row).strip():
                        continue
                    where = f"line {number}"
                    if len(row) != len(_COLUMNS):
                        problems.append((where, f"{len(row)} values, expected {len(_COLUMNS)}"))
                        continue
                    try:
                        values = [float(v) for v in row]
                    except ValueError:
                        problems.append((where, "a value is not a number"))
                        continue
                    t, follower, *rest = values
                    quat = np.array(rest[3:])
                    if not np.all(np.isfinite(values)):
                        problems.append((where, "a value is not finite"))
                    elif follower != int(follower) or follower < 1:
                        problems.append((where, f"follower {row[1]!r} is not a 1-based index"))
                    elif abs(np.linalg.norm(quat) - 1.0) > 1e-3:
                        problems.append((where, "the quaternion is not of unit length"))
                    else:
                        series = rows.setdefault(int(follower), [])
                        if series and t < series[-1][0]:
                            problems.append((where, "time goes back for this follower"))
                        else:
                            series.append((t, rest[:3], quat / np.linalg.norm(quat)))
                    if len(problems) >= 20:
                        break
        except OSError as exc:
            raise ScenarioError([("(file)", f"cannot read: {exc}")], str(path)) from None
        if not rows and not problems:
            problems.append(("(file)", "no poses"))
        if problems:
            raise ScenarioError(problems, str(path))
        return cls(
            {
                f: (
                    np.array([r[0] for r in series]),
                    np.array([r[1] for r in series], float),
                    np.array([matrix_from_quat_wxyz(r[2]) for r in series]),
                )
                for f, series in rows.items()
            }
        )


class ResultReplay(_Samples):
    """The poses of a saved run (a simulation's result.h5): positions, and the attitude
    where the run has one (the rigid body), else level at the scenario's yaw."""

    @classmethod
    def from_result(cls, result, yaw: float = 0.0) -> ResultReplay:
        t, x = np.asarray(result["t"], float), np.asarray(result["x"], float)
        try:
            R = np.asarray(result["attitude"], float)
        except KeyError:
            c, s = np.cos(yaw), np.sin(yaw)
            level = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            R = np.broadcast_to(level, (*x.shape[:2], 3, 3))
        return cls({i + 1: (t, x[:, i], R[:, i]) for i in range(x.shape[1])})


def pose_messages(message: str, sample_s: float, x_enu, R_enu):
    """The MAVLink message carrying one pose (``message``: "vision" or "odometry")."""
    usec = int(round(sample_s * 1e6))
    nan = float("nan")
    unknown = [nan] + [0.0] * 20  # MAVLink's "covariance unknown": NaN first
    if message == "vision":
        fields = ml.vision_fields(x_enu, R_enu)
        return ml.mav.MAVLink_vision_position_estimate_message(usec, *fields, unknown, 0)
    x, y, z, q, *_ = ml.odometry_fields(x_enu, np.zeros(3), R_enu, body_velocity=False)
    return ml.mav.MAVLink_odometry_message(
        usec, ml.FRAME_LOCAL_NED, ml.FRAME_BODY_FRD, x, y, z, q, nan, nan, nan, nan, nan, nan,
        unknown, unknown, 0, ml.mav.MAV_ESTIMATOR_TYPE_MOCAP, 100,
    )  # fmt: skip


def forward(
    source: PoseSource,
    vehicles,
    message: str = "vision",
    rate_hz: float = 100.0,
    duration_s: float | None = None,
    should_stop=lambda: False,
) -> dict[int, int]:
    """Send each vehicle its poses from ``source`` in real time.

    Parameters
    ----------
    source : PoseSource
    vehicles : VehiclesConfig (endpoints, system ids, signing key)
    message : "vision" (VISION_POSITION_ESTIMATE) or "odometry" (ODOMETRY)
    rate_hz : how often the source is read, Hz
    duration_s : stop after this long (default: the source's duration)
    should_stop : polled every period; True stops (an operator's Ctrl-C)

    Returns
    -------
    {follower (1-based): poses sent}
    """
    ml.require_pymavlink()
    if message not in ("vision", "odometry"):
        raise ValueError(f"message must be 'vision' or 'odometry', not {message!r}")
    key = bytes.fromhex(vehicles.signing_key_hex) if vehicles.signing_key_hex else None
    links = {
        v.follower: ml.open_link(v.endpoint, vehicles.gcs_system_id, MOCAP_COMPONENT, key)
        for v in vehicles.vehicle
    }
    end = source.duration_s if duration_s is None else duration_s
    sent = {f: 0 for f in links}
    last = {f: -np.inf for f in links}
    period = 1.0 / rate_hz
    m = ml.mav
    t0 = time.monotonic()
    next_heartbeat = 0.0
    try:
        while not should_stop():
            t = time.monotonic() - t0
            if t > end:
                break
            if t >= next_heartbeat:
                for link in links.values():
                    link.mav.heartbeat_send(
                        m.MAV_TYPE_ONBOARD_CONTROLLER, m.MAV_AUTOPILOT_INVALID, 0, 0,
                        m.MAV_STATE_ACTIVE,
                    )  # fmt: skip
                next_heartbeat = t + 1.0
            for follower, (sample_s, x, R) in source.latest(t).items():
                if follower in links and sample_s > last[follower]:
                    links[follower].mav.send(pose_messages(message, sample_s, x, R))
                    last[follower] = sample_s
                    sent[follower] += 1
            time.sleep(max(0.0, period - (time.monotonic() - t0 - t)))
    finally:
        for link in links.values():
            link.close()
    return sent
