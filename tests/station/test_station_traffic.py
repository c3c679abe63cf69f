"""The station's link to a vehicle under a real PX4's traffic: every message PX4's onboard
link streams, at its rates, and messages the station has never heard of; the state from
ODOMETRY in LOCAL_FRD, the landed state from EXTENDED_SYS_STATE, the vehicle's own TIMESYNC
and PING requests answered."""

from __future__ import annotations

import time

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mav

from safehull.station import mavlink as ml
from safehull.station.launch import free_udp_ports
from safehull.station.link import VehicleLinks
from safehull.station.px4_telemetry import BUILDERS, ONBOARD_RATES_HZ
from safehull.station.record import FlightLog
from safehull.station.vehicle_sim import SimulatedVehicle
from safehull.station.vehicles import demo_vehicles, parse_vehicles


class _Clock:
    def __init__(self):
        self.t0 = time.monotonic()

    def __call__(self):
        return time.monotonic() - self.t0


def _links(port):
    vehicles = parse_vehicles(demo_vehicles([port]), 1)
    events = []
    links = VehicleLinks(
        vehicles, [0], 1, _Clock(), lambda who, text: events.append(text), FlightLog()
    )
    return links, events


def _vehicle(port, scenario_vehicle):
    return SimulatedVehicle(f"udpin:127.0.0.1:{port}", 1, scenario_vehicle, [0.5, -1.0, 1.2])


def test_a_flood_of_px4_traffic_and_unknown_messages_leaves_the_state_exact():
    """Five seconds of PX4's streams at ten times their rates, with unknown message ids and
    corrupt frames between them: the station keeps the newest state exactly, counts no jump,
    refuses nothing, and still sees every COMMAND_ACK."""
    from safehull.scenario.build import load_scenario

    (port,) = free_udp_ports(1)
    links, events = _links(port)
    vehicle = _vehicle(port, load_scenario("experiment").vehicle)
    vehicle.t0 = time.monotonic()
    try:
        links.heartbeats()  # the station speaks first: the vehicle learns its address
        _pump_until(vehicle, lambda: bool(vehicle.link.clients))
        rng = np.random.default_rng(3)
        sent = 0
        for k in range(40):  # 10x PX4's rates in bursts
            vehicle.x[:] = [0.5 + 0.01 * k, -1.0, 1.2]
            for name in ONBOARD_RATES_HZ:
                vehicle.link.mav.send(BUILDERS[name](vehicle, 0.01 * k))
                sent += 1
            vehicle.link.write(bytes([0xFD, 9, 0, 0, 1, 1, 1, 0xAB, 0xCD, 0xEF]) + rng.bytes(11))
            vehicle.link.write(rng.bytes(40))  # line noise
            if k % 10 == 0:
                ack = mav.MAVLink_command_ack_message(400 + k, 0, 0, 0, 255, 190)
                vehicle.link.mav.send(ack)
            links.poll()
        track = links.tracks[0]
        newest = np.array([0.89, -1.0, 1.2])
        _poll_until(links, lambda: np.allclose(track.x, newest, atol=1e-6)
                    and all(400 + k in track.acks for k in range(0, 40, 10)))  # fmt: skip
        assert track.jumps == 0 and track.odometry_refused == 0
        assert all(400 + k in track.acks for k in range(0, 40, 10))
        assert track.landed_state == mav.MAV_LANDED_STATE_IN_AIR
        assert {"LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "ODOMETRY"} <= track.state_sources
        assert sent == 40 * len(ONBOARD_RATES_HZ)
        assert not [e for e in events if "refused" in e or "jump" in e]
        # what the station then asks: its state at its rate, the rest it never reads off
        links.configure_streams(0, 50.0, quiet=True)
        streams = vehicle.streams
        _pump_until(vehicle, lambda: streams.interval_us("ATTITUDE") == -1, receive=True)
        assert streams.interval_us("LOCAL_POSITION_NED") == 20_000
        assert streams.interval_us("ATTITUDE_QUATERNION") == 20_000
        assert streams.interval_us("ODOMETRY") == -1  # LOCAL_POSITION_NED carries the state
        assert streams.interval_us("HIGHRES_IMU") == -1
        assert streams.interval_us("SYS_STATUS") == 200_000  # kept: PX4's 5 Hz
    finally:
        vehicle.close()
        links.close()


def test_odometry_in_local_frd_and_the_vehicles_requests_are_answered():
    (port,) = free_udp_ports(1)
    links, _events = _links(port)
    vehicle_side = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1,
                                              source_component=1, dialect="common")  # fmt: skip
    try:
        links.heartbeats()
        assert vehicle_side.recv_match(type="HEARTBEAT", blocking=True, timeout=5) is not None
        x, v = np.array([1.0, 2.0, 3.0]), np.array([0.1, -0.2, 0.3])
        fx, fy, fz, q, vx, vy, vz, _child = ml.odometry_fields(x, v, np.eye(3))
        nan21 = [float("nan")] + [0.0] * 20
        vehicle_side.mav.odometry_send(1, ml.FRAME_LOCAL_FRD, ml.FRAME_BODY_FRD, fx, fy, fz, q,
                                       vx, vy, vz, 0, 0, 0, nan21, nan21, 0, 6, 100)  # fmt: skip
        vehicle_side.mav.timesync_send(0, 123456789)
        vehicle_side.mav.ping_send(42, 7, 0, 0)
        _poll_until(links, lambda: np.isfinite(links.tracks[0].position_at))
        np.testing.assert_allclose(links.tracks[0].x, x, atol=1e-6)
        np.testing.assert_allclose(links.tracks[0].v, v, atol=1e-6)
        answers = {}
        end = time.monotonic() + 5.0
        while time.monotonic() < end and len(answers) < 2:
            msg = vehicle_side.recv_match(type=["TIMESYNC", "PING"], blocking=True, timeout=0.5)
            if msg is not None and (msg.get_type() == "PING" or msg.ts1 == 123456789):
                answers[msg.get_type()] = msg
        assert answers["TIMESYNC"].tc1 > 0  # the station's clock, ts1 echoed
        ping = answers["PING"]
        assert (ping.seq, ping.time_usec, ping.target_system) == (7, 42, 1)
    finally:
        vehicle_side.close()
        links.close()


def _pump_until(vehicle, condition, timeout_s=5.0, receive=False):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and not condition():
        if receive:  # as its loop does: read, and carry out what it was told
            vehicle._receive(vehicle.now())
        else:
            vehicle.link.recv_match(blocking=False)
        time.sleep(0.005)
    assert condition()


def _poll_until(links, condition, timeout_s=5.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and not condition():
        links.poll()
        time.sleep(0.005)
    assert condition()


def test_setpoints_older_than_the_limit_are_refused_on_the_senders_clock():
    """The vehicle ages each setpoint by its stamp against the sender's clock (offset from
    the TIMESYNC answers to its own requests): 50 ms old is taken, 150 ms refused and
    counted; a sender not synced, or stamping on another clock, is not judged."""
    from safehull.scenario.build import load_scenario

    (port,) = free_udp_ports(1)
    vehicle = _vehicle(port, load_scenario("experiment").vehicle)
    try:
        vehicle.max_setpoint_age_s = 0.1
        station_clock_ns = 7_000_000_000  # the station's clock: 7 s ahead of the vehicle's
        began = time.monotonic_ns()
        sent = began - 2_000_000
        vehicle.clocks.answer(255, sent + 1_000_000 + station_clock_ns, sent)

        def setpoint(age_ms, sender=255):
            stamp = (time.monotonic_ns() + station_clock_ns) / 1e6 - age_ms
            msg = mav.MAVLink_set_attitude_target_message(
                int(stamp) & 0xFFFFFFFF, 1, 1, ml.ATTITUDE_IGNORE_RATES, [1, 0, 0, 0], 0, 0, 0,
                0.5)  # fmt: skip
            msg._header = mav.MAVLink_header(msg.id, srcSystem=sender, srcComponent=190)
            return msg

        assert not vehicle._stale(setpoint(50.0))
        # 50 ms, give or take the time this took (a busy machine can pause the test between
        # the answer, the stamp and the check: the offset's error and the ageing are both
        # bounded by it) and the stamp's 1 ms resolution
        took_ms = (time.monotonic_ns() - began) / 1e6
        assert 50.0 - took_ms - 1.0 <= vehicle.setpoint_age_ms <= 50.0 + took_ms + 1.0
        assert vehicle._stale(setpoint(150.0)) and vehicle.stale_setpoints == 1
        assert not vehicle._stale(setpoint(150.0, sender=42))  # never synced: not judged
        assert not vehicle._stale(setpoint(1e6))  # another clock: not judged
        assert vehicle.stale_setpoints == 1
    finally:
        vehicle.close()


def test_the_ages_the_vehicles_report_are_the_flights_record():
    (port,) = free_udp_ports(1)
    log = FlightLog()
    vehicles = parse_vehicles(demo_vehicles([port]), 1)
    links = VehicleLinks(vehicles, [0], 1, _Clock(), lambda who, text: None, log)
    vehicle_side = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1,
                                              source_component=1, dialect="common")  # fmt: skip
    try:
        links.heartbeats()
        assert vehicle_side.recv_match(type="HEARTBEAT", blocking=True, timeout=5) is not None
        links.measuring = True
        for age_ms in (3.0, 4.0, float("nan")):
            vehicle_side.mav.named_value_float_send(1, b"SP_AGE", age_ms)
        vehicle_side.mav.named_value_float_send(1, b"SP_STALE", 2.0)
        _poll_until(links, lambda: log.setpoints_stale.get(1) == 2)
        np.testing.assert_allclose(log.setpoint_age, [0.003, 0.004])  # NaN: none yet
    finally:
        vehicle_side.close()
        links.close()
