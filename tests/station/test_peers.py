"""Per-vehicle follower processes: the peer messages, the degraded-link
model they travel through, and the merge of the processes' logs into one flight."""

from __future__ import annotations

import socket
import time
from types import SimpleNamespace

import numpy as np
import pytest

import safehull
from safehull.station import peers as pr
from safehull.station.faults import DelayLine, LinkFaults
from safehull.station.record import NOT_FLOWN, flight_summary, merge_follower_logs


def _message(rng, follower=2, seq=17):
    return pr.PeerMessage(follower, pr.FLYING, seq, 1.7e9 + rng.random(), 1.7e9 - 3.25,
                          rng.normal(size=3), rng.normal(size=3), rng.normal(size=3))  # fmt: skip


@pytest.mark.parametrize("key", [None, b"k" * 32])
def test_messages_round_trip_exactly_and_any_corruption_is_refused(rng, key):
    msg = _message(rng)
    data = pr.pack_message(msg, key)
    back = pr.unpack_message(data, key)
    assert (back.follower, back.phase, back.seq) == (msg.follower, msg.phase, msg.seq)
    assert (back.sent_s, back.ready_at_s) == (msg.sent_s, msg.ready_at_s)
    for a, b in ((back.x, msg.x), (back.v, msg.v), (back.vhat, msg.vhat)):
        np.testing.assert_array_equal(a, b)
    for k in rng.choice(len(data), size=20, replace=False):  # any byte flipped
        bad = bytearray(data)
        bad[k] ^= 0x10
        assert pr.unpack_message(bytes(bad), key) is None
    assert pr.unpack_message(data[:-1], key) is None
    assert pr.unpack_message(data, b"x" * 32) is None  # another key
    if key is not None:
        assert pr.unpack_message(pr.pack_message(msg), key) is None  # unsigned


def test_delay_line_holds_drops_and_cuts_as_configured():
    line = DelayLine(LinkFaults(delay_s=0.05), np.random.default_rng(0))
    line.push(1.0, "a")
    assert list(line.due(1.049)) == [] and list(line.due(1.05)) == ["a"]
    lossy = DelayLine(LinkFaults(loss=0.3, seed=1), np.random.default_rng(1))
    for k in range(20_000):
        lossy.push(float(k), k)
    kept = list(lossy.due(1e9))
    assert kept == sorted(kept) and abs(lossy.dropped / 20_000 - 0.3) < 4 * np.sqrt(0.21 / 2e4)
    cut = DelayLine(LinkFaults(kill_link_at_s=5.0), np.random.default_rng(2))
    for t in (4.0, 4.9, 5.0, 6.0):
        cut.push(t, t)
    assert list(cut.due(10.0)) == [4.0, 4.9] and cut.dropped == 2
    unstarted = DelayLine(LinkFaults(kill_link_at_s=5.0), np.random.default_rng(2), epoch=None)
    later = DelayLine(LinkFaults(kill_link_at_s=5.0), np.random.default_rng(2), epoch=2.0)
    for t in (4.0, 6.9, 7.0, 9.0):  # no epoch yet: never cut; epoch 2 s: cut from 7 s
        unstarted.push(t, t)
        later.push(t, t)
    assert list(unstarted.due(10.0)) == [4.0, 6.9, 7.0, 9.0] and unstarted.dropped == 0
    assert list(later.due(10.0)) == [4.0, 6.9] and later.dropped == 2
    jitter = DelayLine(LinkFaults(delay_s=0.01, jitter_s=0.02), np.random.default_rng(3))
    for k in range(1000):
        jitter.push(0.0, k)
    times = [item[0] for item in jitter.queue]
    assert min(times) == 0.0 and max(times) <= 0.03  # never before it was sent


def _ports(n):
    from safehull.station.launch import free_udp_ports

    return [("127.0.0.1", p) for p in free_udp_ports(n)]


def test_peer_link_holds_the_newest_message_and_refuses_replays_and_forgeries(rng):
    key = b"s" * 32
    addresses = _ports(3)
    a, b = pr.PeerLink(0, addresses, key), pr.PeerLink(1, addresses, key)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        a.send(pr.FLYING, np.nan, [1.0, 2.0, 3.0], [0.0, 0.0, 0.5], [0.1, 0.2, 0.3])
        a.send(pr.FLYING, np.nan, [1.5, 2.0, 3.0], [0.0, 0.0, 0.5], [0.1, 0.2, 0.3])
        deadline = time.monotonic() + 2.0
        heard = []
        while len(heard) < 2 and time.monotonic() < deadline:
            heard += b.receive()
            time.sleep(0.005)
        assert [m.seq for m in heard] == [1, 2] and heard[-1].x.tolist() == [1.5, 2.0, 3.0]
        assert all(m.follower == 0 for m in heard)
        # a replay of message 1, a forgery (another key), and one claiming to be from b
        replay = pr.pack_message(heard[0]._replace(x=np.zeros(3)), key)
        forged = pr.pack_message(heard[1]._replace(seq=99), b"f" * 32)
        selfish = pr.pack_message(heard[1]._replace(follower=1, seq=100), key)
        for data in (replay, forged, selfish):
            raw.sendto(data, addresses[1])
        time.sleep(0.05)
        assert b.receive() == [] and b.rejected == 3
    finally:
        a.close(), b.close(), raw.close()


def test_an_emulated_peer_delay_is_kept_between_ticks():
    """The sender thread releases a delayed message on time, not at the next send."""
    addresses = _ports(2)
    a = pr.PeerLink(0, addresses, faults=LinkFaults(delay_s=0.03))
    b = pr.PeerLink(1, addresses)
    b.recording = True
    try:
        for _ in range(5):
            a.send(pr.FLYING, np.nan, np.zeros(3), np.zeros(3), np.zeros(3))
            deadline = time.monotonic() + 1.0
            got = []
            while not got and time.monotonic() < deadline:
                got = b.receive()
                time.sleep(0.001)
            assert len(got) == 1
        assert min(b.delays) >= 0.03 and np.median(b.delays) < 0.06
    finally:
        a.close(), b.close()


def _log(t, x, status=0, lost=False, t0=100.0, events=(), follower=0, n=3):
    steps = len(t)
    x = np.asarray(x, float)
    known = np.full((steps, n, 3), np.nan)
    known[:, :] = x[:, None, :] + np.arange(n)[None, :, None]
    meta = {"follower": follower, "t0_wall_s": t0, "abort_reason": None, "signal": None,
            "lost": lost, "jumps": 0, "peers_lost": [], "peer_messages": 10,
            "peer_rejected": 0, "peer_dropped_by_faults": 0, "peer_delay_median_s": 0.01,
            "peer_delay_p99_s": 0.02, "events": [list(e) for e in events],
            "round_trip_ns": [2_000_000]}  # fmt: skip
    arrays = {"t": np.asarray(t, float), "dt": np.full(steps, 0.01),
              "compute": np.full(steps, 1e-4), "x": x, "v": np.ones((steps, 3)),
              "u": np.tile(np.arange(steps)[:, None], (1, 3)).astype(float),
              "u_nominal": np.zeros((steps, 3)), "delta_hat": np.zeros((steps, 3)),
              "vhat": np.zeros((steps, 3)), "modified": np.zeros(steps, bool),
              "status": np.full(steps, status, dtype=np.int64), "x_known": known,
              "state_age": np.full(steps, 0.004)}  # fmt: skip
    return meta, arrays


def test_merging_follower_logs_onto_one_grid():
    sc = safehull.load_scenario("experiment")
    cfg = SimpleNamespace(rate_hz=100.0)
    # follower 1 ticks on the grid; follower 2 half a tick late, moving at 1 m/s in x
    t1 = np.arange(0.0, 1.0, 0.01)
    t2 = t1[:60] + 0.005
    x1 = np.column_stack([np.zeros_like(t1), -2.0 + 0 * t1, np.ones_like(t1)])
    x2 = np.column_stack([t2, np.zeros_like(t2), np.ones_like(t2)])
    logs = {
        0: _log(t1, x1, t0=100.0, events=[(2.0, None, "mission start")]),
        1: _log(t2, x2, t0=100.5, events=[(1.5, None, "mission start")], follower=1),
    }
    flight = merge_follower_logs(sc, cfg, logs, {2: "killed"})
    grid = np.array(flight.log.t)
    np.testing.assert_allclose(grid, np.arange(0.0, 0.995, 0.01), atol=1e-12)
    x = np.array(flight.log.x)
    inside = (grid >= t2[0]) & (grid <= t2[-1])
    np.testing.assert_allclose(x[inside, 1, 0], grid[inside], atol=1e-12)  # linear in t
    status = np.array(flight.log.status)
    # follower 2 NOT_FLOWN after its last tick; follower 3 (no log) throughout, at the
    # position follower 1 last heard from it
    assert (status[grid > t2[-1] + 0.01, 1] == NOT_FLOWN).all()
    assert (status[:, 2] == NOT_FLOWN).all()
    np.testing.assert_allclose(x[:, 2], x1 + 2.0, atol=1e-12)
    u = np.array(flight.log.u)
    held = np.searchsorted(t2, grid[inside], side="right") - 1
    np.testing.assert_array_equal(u[inside, 1, 0], held)  # commands held, not interpolated
    starts = [e[0] for e in flight.log.events if e[2] == "mission start"]
    assert starts == [2.0, 2.0]  # both on the earliest process's clock
    assert "follower 3: process killed" in flight.abort_reason
    assert flight.lost[2] and not flight.lost[0]
    summary = flight_summary(flight)
    assert summary["architecture"] == "per-vehicle" and summary["status"] == "aborted"
    assert [p["follower"] for p in summary["processes"]] == [1, 2]
    assert summary["link_round_trip_p99_s"] == pytest.approx(0.002)
    assert summary["state_age_median_s"] == pytest.approx(0.004)
