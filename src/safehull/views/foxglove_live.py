"""The live view: a Foxglove WebSocket server (Foxglove's own protocol, from foxglove-sdk)
with the channels of :mod:`.foxglove_scene`, fed by a flight's ticks (``safehull fly
--foxglove``) or by a finished run played back in real time (``safehull run --foxglove``).
Messages carry wall-clock stamps, as a live source does."""

from __future__ import annotations

import threading
import time

import numpy as np

from safehull.views.foxglove_scene import TeamChannels, TeamSample
from safehull.views.mcap_export import result_samples, scene_bounds

#: How often the walls and obstacles are sent again (s of wall time), so that a client that
#: connects late sees them too (a WebSocket keeps no message for later subscribers).
WORLD_EVERY_S = 1.0


def _subscription_listener(view: LiveView):
    """The server's listener: records each subscribed topic on ``view`` and wakes waiters."""
    from foxglove.websocket import ServerListener

    class Subscribed(ServerListener):  # the protocol's other callbacks: its defaults
        def on_subscribe(self, client, channel) -> None:
            with view.changed:
                view.subscriptions[channel.topic] = view.subscriptions.get(channel.topic, 0) + 1
                view.changed.notify_all()
            view.subscribed.set()

        def on_unsubscribe(self, client, channel) -> None:  # also on a client's disconnect
            with view.changed:
                left = view.subscriptions.get(channel.topic, 0) - 1
                if left > 0:
                    view.subscriptions[channel.topic] = left
                else:
                    view.subscriptions.pop(channel.topic, None)
                view.changed.notify_all()

    return Subscribed()


class LiveView:
    """A running Foxglove WebSocket server showing one team.

    Parameters
    ----------
    params : a result's (or :func:`safehull.run.scenario_params`'s) ``params``
    bounds : (lo, hi) of the region drawn, m
    host, port : where it listens (port 0: any free one, see :attr:`port`)
    """

    def __init__(self, params: dict, bounds, host: str = "127.0.0.1", port: int = 8765):
        import foxglove

        #: set when a client first subscribes to any channel
        self.subscribed = threading.Event()
        #: topic -> clients subscribed to it now
        self.subscriptions: dict[str, int] = {}
        self.changed = threading.Condition()
        self.context = foxglove.Context()
        self.channels = TeamChannels(self.context, params, bounds)
        self.server = foxglove.start_server(
            name="safehull",
            host=host,
            port=port,
            context=self.context,
            server_listener=_subscription_listener(self),
        )
        self.host = host
        self._world_at = -np.inf

    def wait_for_subscriptions(self, topics, timeout: float | None = None) -> bool:
        """Wait until clients have subscribed to all of ``topics``; False on timeout."""
        with self.changed:
            return self.changed.wait_for(lambda: set(topics) <= set(self.subscriptions), timeout)

    def wait_until_unsubscribed(self, timeout: float) -> bool:
        """Wait until no client is subscribed to anything (they have what was sent, or left);
        False on timeout. Stopping the server at once could drop what it has still queued."""
        with self.changed:
            return self.changed.wait_for(lambda: not self.subscriptions, timeout)

    @property
    def port(self) -> int:
        return int(self.server.port)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def publish(self, sample: TeamSample, stamp_ns: int | None = None) -> None:
        """Send one sample (stamped ``stamp_ns``, default now), and the world when due."""
        stamp_ns = time.time_ns() if stamp_ns is None else int(stamp_ns)
        now = time.monotonic()
        if now - self._world_at >= WORLD_EVERY_S:
            self.channels.log_world(stamp_ns)
            self._world_at = now
        self.channels.log_sample(stamp_ns, sample)

    def close(self) -> None:
        self.server.stop()


def replay(
    result,
    view: LiveView,
    speed: float = 1.0,
    rate_hz: float = 30.0,
    stop: threading.Event | None = None,
) -> int:
    """Play a finished run on ``view`` at ``speed`` x real time; returns the samples sent.

    Stamps are the wall clock at the start plus the run's time (so Foxglove's live plots
    keep the run's time axis); ``stop`` ends it early."""
    stop = stop or threading.Event()
    began_wall, began = time.time_ns(), time.monotonic()
    sent = 0
    t0 = None
    for sample in result_samples(result, rate_hz):
        t0 = sample.t if t0 is None else t0
        due = began + (sample.t - t0) / speed
        if stop.wait(max(0.0, due - time.monotonic())):
            break
        view.publish(sample, began_wall + int(round((sample.t - t0) * 1e9)))
        sent += 1
    return sent


def result_view(result, host: str, port: int) -> LiveView:
    """A live view sized for a finished run."""
    return LiveView(result.params, scene_bounds(result), host, port)


class FlightPublisher:
    """A flight's mission ticks on a live view, at most ``rate_hz`` a second.

    Called by the ground station after each tick with its flight log (the newest row is the
    tick); reads only that row. The pair margins are computed here from the measured
    positions (the one margin kernel of :mod:`safehull.metrics.margins`).

    Parameters
    ----------
    view : LiveView
    leaders_at : callable(t) -> (M, 3) leader positions at mission time t, m
    metric : (3,) diag (Lambda^-1)^2 ; safe_distance : D_s, m
    """

    def __init__(
        self, view: LiveView, leaders_at, metric, safe_distance: float, rate_hz: float = 30.0
    ):
        from safehull.metrics.margins import nearest_margins

        self.view = view
        self.leaders_at = leaders_at
        self.metric = np.asarray(metric, float)
        self.safe_distance = float(safe_distance)
        self.period = 1.0 / rate_hz
        self.last = -np.inf
        self.sent = 0
        self._margins = nearest_margins
        nearest_margins(np.array([[[0.0, 0, 0], [9.0, 0, 0]]]), self.metric, 1.0)  # compiled now

    def __call__(self, log) -> None:
        t = float(log.t[-1])
        if t - self.last < self.period:
            return
        self.last = t
        x = np.asarray(log.x[-1], float)
        margin, nearest = self._margins(x[None], self.metric, self.safe_distance)
        status = np.asarray(log.status[-1])
        sample = TeamSample(
            t=t,
            x=x,
            leader_p=self.leaders_at(t),
            pair_margin=margin[0],
            nearest_follower=nearest[0] + 1,
            u=log.u[-1],
            u_nominal=log.u_nominal[-1],
            modified=np.asarray(log.modified[-1], bool),
            infeasible=status > 0,
        )
        self.view.publish(sample)
        self.sent += 1
