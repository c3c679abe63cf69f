"""`safehull vehicle-sim` held to PX4's behaviour by an independent client: MAVSDK (the
`mavsdk` package PX4 users script their vehicles with) drives one simulated vehicle through
its own API, as a PX4 user would: discovery, version, health, battery, landed state,
attitude, stream rates, the offboard attitude example, land and wait until landed, motion
capture in, and commands it sends as COMMAND_INT.

The vehicle sends to a port MAVSDK listens on (``--remote-port``, PX4's ``mavlink -o``);
each test starts its own vehicle and waits for it by events (its "ready" line, MAVSDK's
discovery, the telemetry it reports), never by fixed sleeps.
"""

from __future__ import annotations

import math
import time
from contextlib import contextmanager

import numpy as np
import pytest
from mavsdk import ComponentType, Configuration, Mavsdk, log_subscribe
from mavsdk.plugins.action.action import Action, ActionError, ActionResult
from mavsdk.plugins.info.info import Info
from mavsdk.plugins.mocap import mocap as mc
from mavsdk.plugins.offboard.offboard import Attitude, Offboard
from mavsdk.plugins.telemetry.telemetry import FlightMode, LandedState, Telemetry

from safehull.geometry import ned_to_enu
from safehull.scenario.build import load_scenario
from safehull.station import mavlink as ml
from safehull.station.launch import free_udp_ports, start_simulated_vehicles, stop
from safehull.station.px4_commands import PX4_VERSION

pytestmark = pytest.mark.flight
log_subscribe(lambda level, message, file, line: True)  # MAVSDK's own log off the terminal


def wait_for(predicate, timeout_s: float = 20.0, what: str = "condition"):
    """Poll ``predicate`` until it holds (its value returned) or fail after ``timeout_s``."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(0.02)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


@contextmanager
def px4_vehicle(*extra: str, on_ground: bool = True):
    """One vehicle-sim (follower 1 of 'experiment') and a MAVSDK client connected to it:
    yields (system, plugins by name, the vehicle process)."""
    vehicle_port, client_port = free_udp_ports(2)
    extra = ["--remote-port", str(client_port), *(["--start-on-ground"] if on_ground else []),
             *extra]  # fmt: skip
    (proc,) = start_simulated_vehicles("experiment", [], [vehicle_port], None, 90.0, extra)
    mavsdk = plugins = None
    try:
        mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        mavsdk.add_any_connection(f"udpin://127.0.0.1:{client_port}")
        system = mavsdk.first_autopilot(30.0)
        assert system is not None, "MAVSDK found no autopilot"
        plugins = {
            "telemetry": Telemetry(system),
            "action": Action(system),
            "info": Info(system),
            "offboard": Offboard(system),
            "mocap": mc.Mocap(system),
        }
        yield system, plugins, proc
    finally:
        for plugin in (plugins or {}).values():
            plugin.destroy()
        if mavsdk is not None:
            mavsdk.destroy()
        stop([proc])


def test_mavsdk_finds_a_px4_vehicle_with_its_version_health_and_state():
    scenario = load_scenario("experiment")
    start = np.array(scenario.initial_position[0], float)
    start[2] = 0.0
    with px4_vehicle() as (system, p, _proc):
        telemetry, info = p["telemetry"], p["info"]
        version = wait_for(lambda: _or_none(info.get_version), what="AUTOPILOT_VERSION")
        assert (version.flight_sw_major, version.flight_sw_minor, version.flight_sw_patch) == (
            PX4_VERSION
        )
        uid = info.get_identification().hardware_uid
        assert uid.startswith("01") and len(uid) == 36  # system id 1, little-endian
        health = wait_for(lambda: _healthy(telemetry), what="SYS_STATUS health")
        assert health.is_local_position_ok and health.is_home_position_ok
        # indoors, no GPS and no global origin: as on a PX4 flying on motion capture
        assert not health.is_global_position_ok and not telemetry.health_all_ok()
        battery = wait_for(lambda: _finite(telemetry.battery(), "voltage_v"), what="battery")
        # a full 4S pack is 16.8 V, sent in mV; MAVSDK multiplies by 1e-3 in float32
        full = float(np.float32(16800) * np.float32(1e-3))  # 16.8000011...
        assert 14.0 < battery.voltage_v <= full and 0 < battery.remaining_percent <= 100
        assert telemetry.landed_state() == LandedState.ON_GROUND
        assert not telemetry.in_air() and not telemetry.armed()
        euler = wait_for(lambda: _finite(telemetry.attitude_euler(), "yaw_deg"), what="ATTITUDE")
        expected_yaw = math.degrees(ml.yaw_ned(scenario.yaw))
        assert abs(euler.roll_deg) < 1e-3 and abs(euler.pitch_deg) < 1e-3
        assert abs((euler.yaw_deg - expected_yaw + 180) % 360 - 180) < 1e-3
        home = wait_for(lambda: _finite(telemetry.home(), "local_north_m"), what="HOME_POSITION")
        np.testing.assert_allclose(
            ned_to_enu([home.local_north_m, home.local_east_m, home.local_down_m]), start,
            atol=1e-5,
        )  # fmt: skip
        assert telemetry.flight_mode() == FlightMode.POSCTL


def test_the_offboard_attitude_example_flies_holds_lands_and_disarms():
    """MAVSDK's offboard attitude example: a setpoint before the start, arm, offboard; the
    thrust and roll act with PX4's signs; stop() holds; land() lands and PX4 disarms."""
    with px4_vehicle() as (_system, p, proc):
        telemetry, action, offboard = p["telemetry"], p["action"], p["offboard"]
        wait_for(lambda: _healthy(telemetry), what="armable")
        yaw = wait_for(lambda: _finite(telemetry.attitude_euler(), "yaw_deg")).yaw_deg
        offboard.set_attitude(Attitude(0.0, 0.0, yaw, 0.7))  # above MPC_THR_HOVER = 0.5
        action.arm()
        offboard.start()
        wait_for(lambda: telemetry.flight_mode() == FlightMode.OFFBOARD, what="OFFBOARD")
        wait_for(lambda: telemetry.in_air(), what="in the air")
        wait_for(lambda: telemetry.position_velocity_ned().position.down_m < -1.0,
                 what="climbing above 1 m")  # fmt: skip
        offboard.set_attitude(Attitude(10.0, 0.0, yaw, 0.52))  # roll right: toward body +y
        psi = math.radians(yaw)
        right = np.array([-math.sin(psi), math.cos(psi)])  # body y in north/east

        def sideways():
            v = telemetry.position_velocity_ned().velocity
            return float(np.dot([v.north_m_s, v.east_m_s], right)) > 0.3

        wait_for(sideways, timeout_s=5.0, what="moving to the right")
        offboard.stop()
        wait_for(lambda: telemetry.flight_mode() == FlightMode.HOLD, what="HOLD")
        action.land()
        wait_for(lambda: telemetry.landed_state() == LandedState.LANDING, what="LANDING")
        wait_for(lambda: telemetry.landed_state() == LandedState.ON_GROUND, timeout_s=30.0,
                 what="on the ground")  # fmt: skip
        wait_for(lambda: not telemetry.armed(), timeout_s=10.0, what="auto-disarm")
        assert telemetry.status_text().text  # PX4 says what it did (STATUSTEXT)
    assert proc.returncode is not None


def test_stream_rates_follow_set_message_interval():
    with px4_vehicle() as (_system, p, _proc):
        telemetry = p["telemetry"]
        wait_for(lambda: _finite(telemetry.attitude_euler(), "yaw_deg"), what="ATTITUDE")
        default = _count(telemetry.subscribe_attitude_euler,
                         telemetry.unsubscribe_attitude_euler, 1.0)  # fmt: skip
        telemetry.set_rate_attitude_euler(5.0)
        slowed = _count(telemetry.subscribe_attitude_euler,
                        telemetry.unsubscribe_attitude_euler, 2.0)  # fmt: skip
    assert default >= 40  # PX4's onboard link: ATTITUDE at 100 Hz
    assert 4 <= slowed <= 16  # 5 Hz for 2 s


def test_motion_capture_from_mavsdk_reaches_the_vehicle_in_its_frames(tmp_path):
    """Mocap plugin: ODOMETRY in LOCAL_FRD (the frame MAVSDK sends) and
    VISION_POSITION_ESTIMATE; the vehicle keeps each pose as sent (ENU, FLU)."""
    log = tmp_path / "vision.npz"
    sent = []
    with px4_vehicle("--vision-log", str(log)) as (_system, p, proc):
        mocap = p["mocap"]
        nan = [float("nan")]
        for k in range(10):
            north, east, down = 0.1 * k, -0.2 * k, -1.0 - 0.05 * k
            yaw = 0.1 * k
            q = mc.Quaternion(math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
            mocap.set_odometry(mc.Odometry(
                1_000_000 + k, mc.Odometry.MavFrame.LOCAL_FRD,
                mc.PositionBody(north, east, down), q, mc.SpeedBody(0.0, 0.0, 0.0),
                mc.AngularVelocityBody(0.0, 0.0, 0.0), mc.Covariance(nan), mc.Covariance(nan),
            ))  # fmt: skip
            mocap.set_vision_position_estimate(mc.VisionPositionEstimate(
                2_000_000 + k, mc.PositionBody(north, east, down), mc.AngleBody(0.0, 0.0, yaw),
                mc.Covariance(nan),
            ))  # fmt: skip
            sent.append(([north, east, down], yaw))
        p["telemetry"].attitude_euler()  # a round through MAVSDK: the sends have left
        wait_for(lambda: _flushed(p["telemetry"]), timeout_s=5.0, what="the link")
    assert proc.returncode is not None
    got = np.load(log)
    assert len(got["t"]) == 20
    for k, (ned, yaw) in enumerate(sent):
        for t_us in (1_000_000 + k, 2_000_000 + k):
            j = int(np.argmin(np.abs(got["t"] - t_us * 1e-6)))
            np.testing.assert_allclose(got["x"][j], ned_to_enu(ned), atol=1e-5)
            R_ned = ml.matrix_from_quat_wxyz(np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]))
            np.testing.assert_allclose(got["R"][j], ml.attitude_ned_frd_to_enu_flu(R_ned),
                                       atol=1e-5)  # fmt: skip


def test_commands_sent_as_command_int_or_not_implemented_are_answered_not_ignored():
    """goto_location and do_orbit (COMMAND_INT) are refused at once (no global position),
    not left to MAVSDK's time-out; take-off climbs to MIS_TAKEOFF_ALT and reports it."""
    with px4_vehicle() as (_system, p, _proc):
        telemetry, action = p["telemetry"], p["action"]
        wait_for(lambda: _healthy(telemetry), what="armable")
        for call in (lambda: action.goto_location(47.0, 8.0, 500.0, 0.0),
                     lambda: action.do_orbit(5.0, 1.0, 0, 47.0, 8.0, 500.0)):  # fmt: skip
            with pytest.raises(ActionError) as err:
                call()
            assert err.value.result == ActionResult.COMMAND_DENIED
        action.arm()
        action.takeoff()
        wait_for(lambda: telemetry.landed_state() == LandedState.TAKING_OFF, what="TAKEOFF")
        wait_for(lambda: telemetry.flight_mode() == FlightMode.HOLD, timeout_s=20.0,
                 what="take-off done")  # fmt: skip
        down = telemetry.position_velocity_ned().position.down_m
        assert abs(-down - 2.5) < 0.15  # MIS_TAKEOFF_ALT above the floor


def _or_none(call):
    try:
        return call()
    except Exception:  # MAVSDK's "not received yet"
        return None


def _healthy(telemetry):
    h = telemetry.health()
    ok = h.is_gyrometer_calibration_ok and h.is_accelerometer_calibration_ok
    return h if ok and h.is_magnetometer_calibration_ok and h.is_armable else None


def _finite(value, name):
    return value if math.isfinite(getattr(value, name)) else None


def _count(subscribe, unsubscribe, seconds: float) -> int:
    seen = []
    handle = subscribe(lambda *_: seen.append(1))
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        time.sleep(0.05)
    unsubscribe(handle)
    return len(seen)


def _flushed(telemetry) -> bool:
    before = telemetry.attitude_euler().timestamp_us
    return wait_for(lambda: telemetry.attitude_euler().timestamp_us > before, 5.0)
