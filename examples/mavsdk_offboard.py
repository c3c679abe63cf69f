"""MAVSDK flies one simulated PX4 vehicle: the offboard attitude example, as a PX4 user runs it.

    python examples/mavsdk_offboard.py

Starts ``safehull vehicle-sim experiment --follower 1`` on loopback, sending to the port this
script's MAVSDK listens on (``--remote-port``, PX4's ``mavlink start -o``), then: wait for
health, arm, stream an attitude setpoint, start OFFBOARD, climb, roll right, stop offboard
(HOLD), land, and wait until landed and disarmed. Needs ``pip install mavsdk``.
"""

from __future__ import annotations

import time

from mavsdk import ComponentType, Configuration, Mavsdk, log_subscribe
from mavsdk.plugins.action.action import Action
from mavsdk.plugins.info.info import Info
from mavsdk.plugins.offboard.offboard import Attitude, Offboard
from mavsdk.plugins.telemetry.telemetry import FlightMode, LandedState, Telemetry

from safehull.station.launch import free_udp_ports, start_simulated_vehicles, stop


def until(condition, timeout_s: float = 30.0) -> None:
    end = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > end:
            raise SystemExit("timed out")
        time.sleep(0.05)


def main() -> None:
    log_subscribe(lambda level, message, file, line: level < 2)  # warnings and errors shown
    vehicle_port, client_port = free_udp_ports(2)
    procs = start_simulated_vehicles("experiment", [], [vehicle_port], duration_s=120.0,
                                     extra=["--start-on-ground", "--remote-port",
                                            str(client_port)])  # fmt: skip
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        mavsdk.add_any_connection(f"udpin://127.0.0.1:{client_port}")
        system = mavsdk.first_autopilot(30.0)
        telemetry, action, offboard = Telemetry(system), Action(system), Offboard(system)
        until(lambda: telemetry.health().is_armable)
        print("found", Info(system).get_version(), "\n", telemetry.health())
        yaw = telemetry.attitude_euler().yaw_deg
        offboard.set_attitude(Attitude(0.0, 0.0, yaw, 0.7))  # a setpoint before the start
        action.arm()
        offboard.start()
        until(lambda: telemetry.position_velocity_ned().position.down_m < -1.5)
        print("climbed:", telemetry.position_velocity_ned().position)
        offboard.set_attitude(Attitude(10.0, 0.0, yaw, 0.52))  # roll right
        time.sleep(1.0)
        print("rolling right:", telemetry.position_velocity_ned().velocity)
        offboard.stop()
        until(lambda: telemetry.flight_mode() == FlightMode.HOLD)
        action.land()
        until(lambda: telemetry.landed_state() == LandedState.ON_GROUND, 60.0)
        until(lambda: not telemetry.armed(), 10.0)
        print("landed and disarmed:", telemetry.status_text().text)
    finally:
        mavsdk.destroy()
        stop(procs)


if __name__ == "__main__":
    main()
