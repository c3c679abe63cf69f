"""The ground station: ``safehull fly SCENARIO --vehicles VEHICLES.toml``.

Every tick (``rate_hz``) it takes the latest state of every vehicle, runs the simulator's
compiled law on it with the measured dt (:mod:`.controller`), maps each command through
(3)-(4) and sends each vehicle its setpoint (:mod:`.link`). Around the mission, the
offboard protocol as PX4 requires it (:mod:`.protocol`): heartbeats both ways, setpoints
streamed before the switch to OFFBOARD and always after, arm, take-off to the scenario's
start, the mission, land, disarm.

Failsafes (:mod:`.failsafes`), each logged with its time: a vehicle whose state is older
than ``stale_after_s`` (or whose link died) is commanded to land, and from then on the
others' filter treats it as a static obstacle, a vertical cylinder through its last
position (it lands straight down) of radius D_s / 2 + ``lost_margin_m``, and it leaves
their sensing lists; a position that jumps by more than ``jump_limit_m`` in a tick is
refused; Ctrl-C or SIGTERM lands everything. Its graph neighbours keep hearing its last
message (the containment of the others degrades gracefully; a re-planned graph is future
work).

Per-vehicle mode (``own=[i]``, run by ``safehull follower --id I``): the station flies
only follower i's vehicle and computes only its law, on what it hears from the other
followers' processes (:mod:`.per_vehicle`). A peer not heard for ``stale_after_s``, or
that announces it is landing, becomes an obstacle as a lost vehicle does.

The flight's record (metrics, Result) is :mod:`.record`, from :meth:`GroundStation.record`.
"""

from __future__ import annotations

import signal
import time

import numpy as np

from safehull._numba_cache import (
    FOLLOWER_LAW,
    LOOP_COMPILATIONS,
    await_shared,
    first_compilation,
    has_cached_function,
)
from safehull.station import mavlink as ml
from safehull.station import peers as pr
from safehull.station import protocol
from safehull.station.controller import LawNotFlyableError, StationController
from safehull.station.failsafes import StationError, check_arena, own_vehicle_verdict, peer_verdict
from safehull.station.link import VehicleLinks
from safehull.station.per_vehicle import PeerSide
from safehull.station.record import (
    NOT_FLOWN,
    FlightLog,
    FlightRecord,
    flight_result,
    flight_summary,
)
from safehull.station.timing import collect_before_arming, mission_timing


class GroundStation:
    """The station for one scenario and its vehicles (see the module docstring)."""

    def __init__(self, scenario, vehicles, clock=None, on_event=None, own=None, peer_faults=None,
                 on_tick=None):  # fmt: skip
        """``own``: the 0-based followers this process flies (None: all, the central
        station; a list: per-vehicle mode, hearing the others over the peer link, with
        ``peer_faults`` emulated on what it sends). ``on_tick(log)``: called after each
        mission tick with the flight log (its newest row is the tick), e.g. a live view;
        one that raises is dropped with an event, the flight goes on."""
        ml.require_pymavlink()
        self.scenario = scenario
        self.cfg = vehicles
        self.n = n = scenario.n_followers
        self.per_vehicle = own is not None
        self.own = sorted(own) if own is not None else list(range(n))
        # per-vehicle processes share the wall clock (the agreed start, message ages)
        self.clock = clock or (time.time if self.per_vehicle else time.monotonic)
        self.t0 = self.clock()
        self.log = FlightLog()
        self.on_event = on_event  # called with (t, follower or None, text) as it happens
        self.on_tick = on_tick
        self.links = VehicleLinks(vehicles, self.own, n, self.now, self.event, self.log)
        self.tracks = self.links.tracks
        self.peers = None
        if self.per_vehicle:
            self.peers = PeerSide(vehicles, self.own[0], n, self.links.signing_key, peer_faults,
                                  self.clock, self.now, self.event)  # fmt: skip
        self.phase = pr.CONNECTING
        self.abort_reason: str | None = None
        self.signal: int | None = None
        vp = scenario.vehicle
        tilt = [np.radians(v.max_tilt_deg) if v.max_tilt_deg
                else (vp.tilt_max if vp is not None else np.radians(35.0))
                for v in vehicles.vehicle]  # fmt: skip
        check_arena(scenario, vehicles.arena)
        try:
            self.controller = StationController(
                scenario, vehicles.rate_hz, self.own, self.per_vehicle,
                [v.hover_thrust for v in vehicles.vehicle], tilt,
            )  # fmt: skip
        except LawNotFlyableError as exc:
            raise StationError(str(exc)) from None

    def warm_up(self) -> None:
        """Compile everything a tick calls before any vehicle is armed (numba caches it on
        disk): a compilation inside the mission would stall the ticks for seconds."""
        x = np.asarray(self.scenario.initial_position, float)
        # The law's one compiled copy, shared with every other station or follower process.
        cached = has_cached_function("follower", "compiled_follower_law")
        if not cached:  # a simulator compiling now writes the law it shares with this tick
            await_shared((FOLLOWER_LAW,), LOOP_COMPILATIONS)
        with first_compilation("follower_law", cached):
            self.controller.tick(0.0, 1.0 / self.cfg.rate_hz, x.copy(), np.zeros_like(x),
                                 dry=True)  # fmt: skip
        self.controller.attitude_setpoints(np.tile(np.eye(3), (self.n, 1, 1)))

    # --- the link -----------------------------------------------------------------------
    def now(self) -> float:
        return self.clock() - self.t0

    def event(self, follower: int | None, text: str) -> None:
        entry = (round(self.now(), 3), follower, text)
        self.log.events.append(entry)
        if self.on_event is not None:
            self.on_event(*entry)

    def poll(self) -> None:
        """Read every waiting message of every vehicle (and of every peer)."""
        self.links.poll()
        if self.peers is not None:
            self.peers.hear(self.tracks, self.controller.peer_vhat)

    def announce(self) -> None:
        """Per-vehicle mode: tell the other followers this one's state, estimate, phase."""
        if self.peers is not None:
            i = self.own[0]
            self.peers.announce(self.phase, self.tracks[i], self.controller.vhat[i])

    def heartbeats(self) -> None:
        """GCS heartbeats and round trips; between mission ticks, the announcements."""
        self.links.heartbeats()
        if self.peers is not None and self.now() >= self.peers.next_announce:
            self.announce()

    def listen(self) -> None:
        self.poll()
        self.heartbeats()

    def pump(self) -> None:
        """Keep every link alive while waiting: read, heartbeat, hold."""
        self.listen()
        self.links.send_holds(self.scenario.yaw)

    def pump_and_check(self) -> None:
        self.pump()
        self.check_links()

    def send_commands(self) -> None:
        """Every flying follower's command as its setpoint (attitude setpoints computed for
        all in one compiled call)."""
        ctl = self.controller
        if self.cfg.setpoint == "attitude":
            ctl.attitude_setpoints(np.array([track.R for track in self.tracks]))
        for i in self.own:
            if self.tracks[i].lost or not ctl.report.finite[i]:
                continue
            if self.cfg.setpoint == "acceleration":
                self.links.send_acceleration(i, ctl.u[i] + ctl.gravity)
            else:
                self.links.send_attitude(i, ctl.q[i], ctl.throttle[i])

    # --- failsafes ----------------------------------------------------------------------
    def check_links(self, peers: bool = False) -> None:
        """Own vehicles: stale state or outside the arena -> lost, landed (or held). With
        ``peers`` (during the mission): a peer not heard for stale_after_s or landing ->
        lost. Every lost vehicle an obstacle for the others from then on."""
        now = self.now()
        for i, track in enumerate(self.tracks):
            if track.lost:
                continue
            if i not in self.links.links:
                if not peers:
                    continue
                landing = self.peers is not None and self.peers.phase[i] == pr.LANDING
                verdict = peer_verdict(track, now, self.cfg.stale_after_s, landing)
                if verdict is not None:
                    track.lost = True
                    self.event(i + 1, f"{verdict.reason}: lost; an obstacle from now on")
                    self.lost_vehicles_as_obstacles()
                continue
            verdict = own_vehicle_verdict(track, now, self.cfg, flying=peers)
            if verdict is None:
                continue
            track.lost = True
            action = "hold" if verdict.hold else "land"
            self.event(i + 1, f"{verdict.reason}: lost; commanded to {action}, an obstacle for "
                              "the others")  # fmt: skip
            if verdict.hold:  # the cylinder below also covers its own landing failsafe
                self.links.loiter(i)
            else:
                self.links.land(i)
            if self.per_vehicle:
                self.phase = pr.LANDING
                self.announce()
            self.lost_vehicles_as_obstacles()

    def lost_vehicles_as_obstacles(self) -> None:
        lost = np.array([t.lost for t in self.tracks])
        positions = np.array([t.x for t in self.tracks])
        self.controller.treat_as_obstacles(lost, positions, self.cfg.lost_margin_m)

    def abort(self, reason: str | None) -> None:
        if reason is not None and self.abort_reason is None:
            self.abort_reason = reason
            self.event(None, f"abort: {reason}")
            self.phase = pr.LANDING

    def aborted(self) -> bool:
        return self.abort_reason is not None

    # --- the flight ---------------------------------------------------------------------
    def fly(self) -> dict:
        """Connect, arm, take off, fly the mission, land; returns the flight summary."""
        collect_before_arming(self.cfg)
        handlers = {}

        def on_signal(signum, _frame):
            self.signal = signum
            self.abort(f"operator ({signal.Signals(signum).name})")

        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                handlers[sig] = signal.signal(sig, on_signal)
            except ValueError:  # not the main thread
                pass
        self.t0 = self.clock()  # event times count from the start of the flight
        self.links.restart_clocks()
        cfg, links, own = self.cfg, self.links, self.own
        start = np.asarray(self.scenario.initial_position, float)
        try:
            self.abort(protocol.wait_for_vehicles(links, own, cfg, self.listen, self.aborted))
            if not self.aborted():
                self.abort(protocol.arm_and_offboard(links, own, cfg, self.pump))
            if not self.aborted():
                self.abort(protocol.take_off(links, own, start, cfg, self.pump_and_check,
                                             self.aborted))  # fmt: skip
            if not self.aborted():
                self._mission()
        finally:
            if self.phase != pr.DONE:
                self.phase = pr.LANDING
            self.announce()
            protocol.land_all(links, own, cfg, self.listen)
            for sig, handler in handlers.items():
                signal.signal(sig, handler)
        return self.summary()

    def _agree_start(self) -> float | None:
        """Per-vehicle mode: the mission's start agreed with the other processes."""
        self.phase = pr.READY
        start, why = self.peers.agree_start(
            self.t0, self.cfg, self.pump_and_check, self.pump,
            lambda: any(self.tracks[i].lost for i in self.own), self.aborted,
        )  # fmt: skip
        self.abort(why)
        return start

    def _mission(self) -> None:
        # The timing is held before the start is agreed: the collection it begins with
        # takes tens of ms, which would otherwise make each process's first ticks late.
        with mission_timing(self.cfg, lambda text: self.event(None, text)):
            self._start_mission()

    def _start_mission(self) -> None:
        horizon = self.scenario.horizon
        period = 1.0 / self.cfg.rate_hz
        start = self._agree_start() if self.per_vehicle else self.now()
        if start is None:
            return
        ctl = self.controller
        self.phase = pr.FLYING
        self.links.measuring = True  # round trips from now on
        if self.peers is not None:
            self.peers.link.recording = True
        ctl.start_observers(np.array([t.x for t in self.tracks]),
                            np.array([t.v for t in self.tracks]))  # fmt: skip
        self._fly_mission(start, horizon, period)

    def _fly_mission(self, start: float, horizon: float, period: float) -> None:
        """The ticks, from ``start`` (station time)."""
        ctl, log = self.controller, self.log
        self.event(None, "mission start")
        last = None
        next_tick = start
        extra = [self.peers.socket] if self.peers is not None else []
        while self.abort_reason is None:
            now = self.now()
            t = now - start
            if t > horizon:
                break
            dt = period if last is None else now - last
            last = now
            self.listen()
            self.check_links(peers=True)
            if all(track.lost for track in self.tracks):
                self.abort("every vehicle lost")
                break
            x = np.array([track.x for track in self.tracks])
            v = np.array([track.v for track in self.tracks])
            began, began_s = time.perf_counter(), self.now()
            ctl.tick(t, dt, x, v)
            self.send_commands()
            self.announce()
            log.compute.append(time.perf_counter() - began)
            log.t.append(t)
            log.dt.append(dt)
            log.x.append(x)
            log.v.append(v)
            log.u.append(ctl.u.copy())
            log.u_nominal.append(ctl.u_nominal.copy())
            log.delta_hat.append(ctl.eso[:, :, 2].copy())
            log.vhat.append(ctl.vhat.copy())
            log.modified.append(ctl.report.modified.copy())
            status = ctl.report.status.copy()
            status[[track.lost for track in self.tracks]] = NOT_FLOWN
            log.status.append(status)
            age = np.full(self.n, np.nan)
            for i in self.own:
                age[i] = began_s - self.tracks[i].position_at
            log.state_age.append(age)
            if self.on_tick is not None:
                self._observe_tick()
            next_tick += period
            self.links.wait_until(next_tick, self.poll, extra)
        self.links.measuring = False
        if self.abort_reason is None:
            self.event(None, "mission end")
            self.phase = pr.DONE

    def _observe_tick(self) -> None:
        try:
            self.on_tick(self.log)
        except Exception as exc:  # noqa: BLE001 - a view never takes a flight down
            self.on_tick = None
            self.event(None, f"on_tick failed ({type(exc).__name__}: {exc}); dropped, the "
                             "flight goes on")  # fmt: skip

    # --- the record ---------------------------------------------------------------------
    def record(self) -> FlightRecord:
        """The flight as plain data (what :mod:`.record` needs, nothing of the links)."""
        return FlightRecord(
            scenario=self.scenario, rate_hz=float(self.cfg.rate_hz), log=self.log,
            lost=[t.lost for t in self.tracks], jumps=[t.jumps for t in self.tracks],
            abort_reason=self.abort_reason, signal=self.signal,
            infeasibility=self.controller.infeasibility(),
        )  # fmt: skip

    def summary(self, reference=None) -> dict:
        """The flight's metrics (:func:`safehull.station.record.flight_summary`)."""
        return flight_summary(self.record(), reference)

    def result(self, reference=None):
        """The flight as a Result (:func:`safehull.station.record.flight_result`)."""
        return flight_result(self.record(), reference)

    def close(self) -> None:
        self.links.close()
        if self.peers is not None:
            self.peers.close()
