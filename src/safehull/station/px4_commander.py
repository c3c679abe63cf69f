"""PX4's commander for one simulated vehicle: arming, the flight mode, the land detector's
word, and the failsafes, with the PX4 parameters that govern them (:class:`Px4Params`).

It is told what the body does (:meth:`Commander.ground_contact`, from the rigid-body
model's floor contact) and what the link brings (setpoint times, commands), and decides
what the vehicle flies: the physics and the link stay in
:mod:`~safehull.station.vehicle_sim`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from safehull.station import mavlink as ml

POSCTL, OFFBOARD, LAND, LOITER, TAKEOFF = "posctl", "offboard", "land", "loiter", "takeoff"
CUSTOM_MODES = {
    POSCTL: (ml.MAIN_MODE_POSCTL, 0),
    OFFBOARD: (ml.MAIN_MODE_OFFBOARD, 0),
    LAND: (ml.MAIN_MODE_AUTO, ml.SUB_MODE_AUTO_LAND),
    LOITER: (ml.MAIN_MODE_AUTO, ml.SUB_MODE_AUTO_LOITER),
    TAKEOFF: (ml.MAIN_MODE_AUTO, ml.SUB_MODE_AUTO_TAKEOFF),
}


@dataclass(frozen=True)
class Px4Params:
    """The PX4 parameters the simulated vehicle honours, with PX4's defaults.

    offboard_loss_s : COM_OF_LOSS_T, s without an offboard setpoint before the loss action
    offboard_loss_action : COM_OBL_RC_ACT, "land" (4) or "hold" (5); PX4's default,
        Position mode, needs a remote control this vehicle does not have
    disarm_land_s : COM_DISARM_LAND, s landed before the auto-disarm (< 0: never)
    disarm_preflight_s : COM_DISARM_PRFLT, s armed on the ground without a take-off
        before the auto-disarm (< 0: never)
    land_speed : MPC_LAND_SPEED, m/s
    takeoff_altitude : MIS_TAKEOFF_ALT, m above where it was armed
    """

    offboard_loss_s: float = 1.0
    offboard_loss_action: str = "land"
    disarm_land_s: float = 2.0
    disarm_preflight_s: float = 10.0
    land_speed: float = 0.7
    takeoff_altitude: float = 2.5


class Commander:
    """Arming and the flight mode of one vehicle at position ``x`` (ENU, the body's own
    array, read, never written); ``say(t, text)`` reports an event to the vehicle's log
    and its STATUSTEXT.

    A vehicle that starts in the air is armed and holding (LOITER), one on the floor
    disarmed in POSCTL (position mode: on the ground, idle).
    """

    def __init__(self, px4: Px4Params, x: np.ndarray, on_ground: bool,
                 say: Callable[[float, str], None]):  # fmt: skip
        self.px4 = px4
        self.x = x
        self.say = say
        self.on_ground = on_ground
        self.armed = not on_ground
        self.mode = POSCTL if on_ground else LOITER
        self.hold_at = x.copy()
        self.home = x.copy()
        self.armed_at = None if on_ground else 0.0
        self.took_off_at = None if on_ground else 0.0
        self.ground_since = None  # armed and resting on the floor since, s
        self.last_setpoint = -np.inf
        self.offboard_since = None  # the first entry into OFFBOARD, s

    def streaming(self, t: float) -> bool:
        """Whether offboard setpoints arrive (the last one younger than COM_OF_LOSS_T)."""
        return t - self.last_setpoint < self.px4.offboard_loss_s

    def _hold_here(self) -> None:
        self.hold_at = self.x.copy()

    def arm(self, t: float) -> bool:
        if self.mode in (LAND, TAKEOFF) and not self.armed:
            return False
        if self.mode == OFFBOARD and not self.streaming(t):
            return False
        if not self.armed:
            self.armed, self.armed_at = True, t
            self.took_off_at = None if self.on_ground else t
            self.ground_since = t if self.on_ground else None
            self.home = self.x.copy()
            if self.mode != OFFBOARD:
                self._hold_here()
            self.say(t, "armed")
        return True

    def disarm(self, t: float, forced: bool = False) -> bool:
        if self.armed and not (self.on_ground or forced):
            return False  # PX4 refuses a disarm in the air unless forced
        if self.armed:
            self.armed, self.ground_since = False, None
            self.say(t, "disarmed")
        return True

    def set_mode(self, main: int, sub: int, t: float) -> int:
        """MAV_CMD_DO_SET_MODE's result for PX4 main mode ``main`` / sub mode ``sub``."""
        m = ml.mav
        if main == ml.MAIN_MODE_OFFBOARD:
            if not self.streaming(t):  # PX4 refuses offboard without a setpoint stream
                return m.MAV_RESULT_TEMPORARILY_REJECTED
            if self.mode != OFFBOARD:
                self.mode = OFFBOARD
                self.say(t, "offboard")
                if self.offboard_since is None:
                    self.offboard_since = t
            return m.MAV_RESULT_ACCEPTED
        if main == ml.MAIN_MODE_POSCTL:
            self.mode = POSCTL
            self._hold_here()
            return m.MAV_RESULT_ACCEPTED
        if main == ml.MAIN_MODE_AUTO and sub == ml.SUB_MODE_AUTO_LAND:
            return m.MAV_RESULT_ACCEPTED if self.land(t) else m.MAV_RESULT_DENIED
        if main == ml.MAIN_MODE_AUTO and sub == ml.SUB_MODE_AUTO_TAKEOFF:
            return m.MAV_RESULT_ACCEPTED if self.takeoff(t) else m.MAV_RESULT_DENIED
        if main == ml.MAIN_MODE_AUTO and sub == ml.SUB_MODE_AUTO_LOITER:
            self.mode = LOITER
            self._hold_here()
            return m.MAV_RESULT_ACCEPTED
        return m.MAV_RESULT_DENIED

    def land(self, t: float) -> bool:
        if self.mode != LAND:
            self.mode = LAND
            self._hold_here()  # straight down from where it is
            self.say(t, "landing")
        return True

    def takeoff(self, t: float) -> bool:
        if not self.armed:
            return False
        self.mode = TAKEOFF
        self.hold_at = self.home + np.array([0.0, 0.0, self.px4.takeoff_altitude])
        self.say(t, "taking off")
        return True

    def ground_contact(self, t: float, resting: bool) -> None:
        """The land detector: the body rests on the floor (``resting``) or not."""
        if resting and not self.on_ground:
            self.ground_since = t if self.armed else None
            if self.mode == LAND:
                self.say(t, "landed")
        elif not resting and self.on_ground:
            self.ground_since = None
            if self.took_off_at is None and self.armed:
                self.took_off_at = t
        self.on_ground = bool(resting)

    def failsafes(self, t: float) -> None:
        """The offboard loss action, the take-off's end, and the two auto-disarms."""
        if self.mode == OFFBOARD and not self.streaming(t):
            if not self.armed:
                self.mode = POSCTL
            elif self.px4.offboard_loss_action == "hold":
                self.mode = LOITER
                self._hold_here()
                self.say(t, "offboard setpoints lost: holding")
            else:
                self.mode = LAND
                self._hold_here()
                self.say(t, "offboard setpoints lost: landing")
        if self.mode == TAKEOFF and np.linalg.norm(self.x - self.hold_at) < 0.1:
            self.mode = LOITER
        if self.armed and self.on_ground and self.ground_since is not None:
            flown = self.took_off_at is not None
            wait = self.px4.disarm_land_s if flown else self.px4.disarm_preflight_s
            if wait >= 0 and t - self.ground_since >= wait:
                self.armed, self.ground_since = False, None
                self.say(t, "landed: disarmed" if flown else "not taken off: disarmed")
                if self.mode in (LAND, TAKEOFF):
                    self.mode = LOITER

    def landed_state(self) -> int:
        """MAV_LANDED_STATE as PX4's land detector reports it."""
        m = ml.mav
        if self.on_ground:
            return m.MAV_LANDED_STATE_ON_GROUND
        if self.mode == TAKEOFF:
            return m.MAV_LANDED_STATE_TAKEOFF
        return m.MAV_LANDED_STATE_LANDING if self.mode == LAND else m.MAV_LANDED_STATE_IN_AIR

    def custom_mode(self) -> int:
        return ml.px4_custom_mode(*CUSTOM_MODES[self.mode])

    def base_mode(self) -> int:
        """HEARTBEAT's base_mode as PX4 fills it: custom mode, the per-mode flags, armed."""
        m = ml.mav
        base = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | m.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.mode == POSCTL:
            base |= m.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        else:  # OFFBOARD and the AUTO modes
            base |= m.MAV_MODE_FLAG_AUTO_ENABLED | m.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            base |= m.MAV_MODE_FLAG_SAFETY_ARMED
        return base
