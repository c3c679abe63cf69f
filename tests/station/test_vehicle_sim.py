"""The simulated vehicle's PX4 logic without a link: the commander's modes, arming and
failsafes against PX4's parameters, the stream schedule, the commands' answers."""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from safehull.station import mavlink as ml
from safehull.station.px4_commander import LAND, LOITER, OFFBOARD, POSCTL, Commander, Px4Params
from safehull.station.px4_commands import FLIGHT_SW_VERSION, PX4_VERSION, handle_command
from safehull.station.px4_telemetry import BUILDERS, ONBOARD_RATES_HZ, StreamSchedule
from safehull.station.vehicle_sim import _stream_rates


def _commander(on_ground=True, **params):
    said = []
    x = np.array([1.0, 2.0, 0.0 if on_ground else 1.5])
    cmd = Commander(Px4Params(**params), x, on_ground, lambda t, text: said.append((t, text)))
    return cmd, x, said


def test_offboard_needs_a_setpoint_stream_and_may_be_entered_disarmed():
    cmd, _x, said = _commander()
    assert cmd.set_mode(ml.MAIN_MODE_OFFBOARD, 0, 5.0) == mav.MAV_RESULT_TEMPORARILY_REJECTED
    cmd.last_setpoint = 4.5  # streaming: the last setpoint younger than COM_OF_LOSS_T
    assert cmd.set_mode(ml.MAIN_MODE_OFFBOARD, 0, 5.0) == mav.MAV_RESULT_ACCEPTED
    assert cmd.mode == OFFBOARD and not cmd.armed and cmd.offboard_since == 5.0
    assert cmd.arm(5.1) and cmd.armed  # arming in OFFBOARD (PX4 >= 1.14)
    assert [text for _, text in said] == ["offboard", "armed"]


@pytest.mark.parametrize("action, mode", [("land", LAND), ("hold", LOITER)])
def test_setpoint_loss_acts_after_com_of_loss_t(action, mode):
    cmd, x, said = _commander(on_ground=False, offboard_loss_s=1.0, offboard_loss_action=action)
    cmd.last_setpoint = 10.0
    assert cmd.set_mode(ml.MAIN_MODE_OFFBOARD, 0, 10.0) == mav.MAV_RESULT_ACCEPTED
    cmd.failsafes(10.99)
    assert cmd.mode == OFFBOARD
    cmd.failsafes(11.01)
    assert cmd.mode == mode and said[-1][1].startswith("offboard setpoints lost")
    np.testing.assert_array_equal(cmd.hold_at, x)  # from where it was


def test_auto_disarm_after_landing_and_before_any_take_off():
    cmd, _x, said = _commander(disarm_land_s=2.0, disarm_preflight_s=10.0)
    cmd.arm(0.0)
    cmd.failsafes(9.9)
    assert cmd.armed  # COM_DISARM_PRFLT not yet
    cmd.failsafes(10.0)
    assert not cmd.armed and said[-1][1] == "not taken off: disarmed"
    cmd.arm(20.0)
    cmd.ground_contact(20.5, resting=False)  # lift-off
    assert cmd.took_off_at == 20.5
    cmd.land(30.0)
    cmd.ground_contact(35.0, resting=True)  # touch-down
    cmd.failsafes(36.9)
    assert cmd.armed
    cmd.failsafes(37.0)  # COM_DISARM_LAND after the touch-down
    assert not cmd.armed and said[-1][1] == "landed: disarmed"


def test_disarm_in_the_air_only_when_forced():
    cmd, _x, _said = _commander(on_ground=False)
    assert not cmd.disarm(1.0) and cmd.armed
    assert cmd.disarm(1.0, forced=True) and not cmd.armed


def test_landed_state_and_heartbeat_flags_as_px4_sets_them():
    cmd, _x, _said = _commander()
    assert cmd.landed_state() == mav.MAV_LANDED_STATE_ON_GROUND
    base = cmd.base_mode()
    assert base & mav.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    assert not base & mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert ml.px4_mode_of(cmd.custom_mode()) == (ml.MAIN_MODE_POSCTL, 0)
    cmd.arm(0.0)
    assert cmd.takeoff(0.1) and cmd.landed_state() == mav.MAV_LANDED_STATE_ON_GROUND
    cmd.ground_contact(0.5, resting=False)  # the land detector: off the floor
    assert cmd.landed_state() == mav.MAV_LANDED_STATE_TAKEOFF
    base = cmd.base_mode()
    assert base & mav.MAV_MODE_FLAG_SAFETY_ARMED and base & mav.MAV_MODE_FLAG_GUIDED_ENABLED
    cmd.x[:] = cmd.hold_at  # at MIS_TAKEOFF_ALT: the take-off ends in a hold
    cmd.failsafes(5.0)
    assert cmd.mode == LOITER and cmd.landed_state() == mav.MAV_LANDED_STATE_IN_AIR
    cmd.land(6.0)
    assert cmd.landed_state() == mav.MAV_LANDED_STATE_LANDING
    assert cmd.mode == LAND and cmd.set_mode(ml.MAIN_MODE_POSCTL, 0, 7.0) == 0
    assert cmd.mode == POSCTL


def test_stream_schedule_rates_intervals_and_no_bursts():
    streams = StreamSchedule({"ATTITUDE": 100.0, "SYS_STATUS": 5.0})
    sent = sum("ATTITUDE" in streams.due(k * 0.001) for k in range(1000))
    assert sent == 100  # 1 s at 1 kHz polling
    streams.set_interval("ATTITUDE", 200_000, 1.0)
    assert streams.interval_us("ATTITUDE") == 200_000
    assert sum("ATTITUDE" in streams.due(1.0 + k * 0.001) for k in range(1000)) == 5
    streams.set_interval("ATTITUDE", -1, 2.0)
    assert streams.interval_us("ATTITUDE") == -1 and "ATTITUDE" not in streams.due(3.0)
    streams.set_interval("ATTITUDE", 0, 3.0)  # back to its default
    assert streams.interval_us("ATTITUDE") == 10_000
    assert streams.due(100.0).count("SYS_STATUS") == 1  # a stalled process: one, not 485


def test_stream_tables():
    px4 = _stream_rates("px4", "local_position", None)
    assert px4 == ONBOARD_RATES_HZ  # PX4's onboard mode as it is
    assert set(ONBOARD_RATES_HZ) <= set(BUILDERS)
    odometry = _stream_rates("px4", "odometry", 80.0)
    assert odometry["ODOMETRY"] == 80.0 and "LOCAL_POSITION_NED" not in odometry
    state = _stream_rates("state", "local_position", 50.0)
    assert state == {"LOCAL_POSITION_NED": 50.0, "ATTITUDE_QUATERNION": 50.0}
    with pytest.raises(ValueError, match="streams"):
        _stream_rates("all", "local_position", None)


class _Vehicle:
    """What handle_command reads and writes of a vehicle."""

    def __init__(self):
        self.system_id = 7
        self.cmd, self.x, _ = _commander()
        self.streams = StreamSchedule(ONBOARD_RATES_HZ)
        self.sent, self.acks, self.events = [], [], []
        self.flight_uuid = 1

    def send(self, msg):
        self.sent.append(msg)

    def ack(self, request, command, result):
        self.acks.append((command, result))

    def event(self, t, text):
        self.events.append(text)


def _command(v, command, *params, kind="long"):
    p = list(params) + [0.0] * (7 - len(params))
    if kind == "long":
        msg = mav.MAVLink_command_long_message(7, 1, command, 0, *p)
    else:
        msg = mav.MAVLink_command_int_message(7, 1, 0, command, 0, 0, *p[:4], 0, 0, p[6])
    handle_command(v, msg, 1.0)
    return v.acks[-1][1]


def test_every_command_is_answered_the_way_px4_answers_it():
    v = _Vehicle()
    ok, denied = mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_DENIED
    assert _command(v, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == ok
    version = v.sent[-1]
    assert version.get_type() == "AUTOPILOT_VERSION"
    assert version.flight_sw_version == FLIGHT_SW_VERSION
    assert (version.flight_sw_version >> 24, (version.flight_sw_version >> 16) & 0xFF) == (
        PX4_VERSION[:2]
    )
    assert _command(v, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_HOME_POSITION) == ok
    assert v.sent[-1].get_type() == "HOME_POSITION"
    assert _command(v, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE, 50_000) == ok
    assert v.streams.interval_us("ATTITUDE") == 50_000
    assert _command(v, mav.MAV_CMD_GET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE) == ok
    assert v.sent[-1].interval_us == 50_000
    assert _command(v, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000) == denied  # no such id
    assert _command(v, mav.MAV_CMD_DO_REPOSITION, kind="int") == denied
    assert _command(v, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, kind="int") == ok and v.cmd.armed
    assert _command(v, mav.MAV_CMD_DO_SET_MODE, 1.0, float("nan"), float("nan")) == denied
    assert _command(v, mav.MAV_CMD_DO_SET_MODE, 1.0, ml.MAIN_MODE_AUTO,
                    ml.SUB_MODE_AUTO_LOITER) == ok  # fmt: skip
    assert v.cmd.mode == LOITER
    assert _command(v, mav.MAV_CMD_DO_FLIGHTTERMINATION, 1.0) == mav.MAV_RESULT_UNSUPPORTED
    assert _command(v, mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1.0) == ok
    assert v.sent[-1].get_type() == "AUTOPILOT_VERSION"


def test_sender_clock_offset_from_the_shortest_round_trip():
    from safehull.station.freshness import SenderClocks

    clocks = SenderClocks(keep=3)
    ahead = 5_000_000_000  # the sender's clock, 5 s ahead
    # answers with 2 ms and 10 ms round trips; the long one queued 8 ms on the way back
    clocks.answer(9, 1_000_000 + ahead + 1_000_000, 1_000_000, now_ns=3_000_000)
    clocks.answer(9, 20_000_000 + ahead + 1_000_000, 20_000_000, now_ns=30_000_000)
    stamp_ms = (100_000_000 + ahead) / 1e6 - 40.0  # stamped 40 ms before "now" over there
    assert clocks.age_ms(9, stamp_ms, now_ns=100_000_000) == pytest.approx(40.0, abs=1e-6)
    assert clocks.age_ms(8, stamp_ms, now_ns=100_000_000) is None  # never synced
    assert clocks.age_ms(9, 1e9, now_ns=100_000_000) is None  # another clock
    for k in range(3):  # the short sample ages out of the ten (here three) newest: the
        # offset is then a 10 ms round trip's, 1 ms short (4 ms out, 6 ms back)
        clocks.answer(9, 40_000_000 + ahead + 4_000_000 + k, 40_000_000, now_ns=50_000_000)
    assert len(clocks.samples[9]) == 3
    assert clocks.age_ms(9, stamp_ms, now_ns=100_000_000) == pytest.approx(39.0, abs=1e-5)
