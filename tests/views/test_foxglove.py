"""Foxglove: the MCAP export read back with the MCAP project's own reader and protobuf
decoder (schemas, counts, times, the run's numbers in the messages, the world's geometry),
and the live WebSocket view received by a client speaking Foxglove's protocol."""

from __future__ import annotations

import json
import struct
import threading
import types

import numpy as np
import pytest

pytest.importorskip("foxglove")
from mcap.reader import make_reader  # noqa: E402
from mcap_protobuf.decoder import DecoderFactory  # noqa: E402
from websockets.sync.client import connect  # noqa: E402

from safehull.cli.main import main  # noqa: E402
from safehull.geometry import matrix_from_quat_xyzw, rotation_about  # noqa: E402
from safehull.results.result import Result  # noqa: E402
from safehull.views.foxglove_live import FlightPublisher, LiveView, replay, result_view  # noqa: E402
from safehull.views.foxglove_scene import ENTITY_FOLLOWERS, POINT_FIELDS, TOPICS  # noqa: E402
from safehull.views.mcap_export import export_mcap, sample_indices, scene_bounds  # noqa: E402


def _read(path, topics=None):
    """(summary, [(topic, log_time, decoded)]) of an MCAP file; JSON payloads as dicts."""
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        out = []
        for schema, channel, message in reader.iter_messages(topics=topics):
            if channel.message_encoding == "json":
                out.append((channel.topic, message.log_time, json.loads(message.data)))
            else:
                decoder = DecoderFactory().decoder_for(channel.message_encoding, schema)
                out.append((channel.topic, message.log_time, decoder(message.data)))
        attachments = {a.name: a.data for a in reader.iter_attachments()}
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return summary, out, attachments, metadata


def _counts(summary) -> dict:
    return {summary.channels[c].topic: n
            for c, n in summary.statistics.channel_message_counts.items()}  # fmt: skip


def _xyz(v) -> np.ndarray:
    return np.array([v.x, v.y, v.z])


def _rotation(q) -> np.ndarray:
    return matrix_from_quat_xyzw(np.array([q.x, q.y, q.z, q.w]))


def test_mcap_of_paper_ecbf_holds_the_run(paper_runs, tmp_path):
    """Every channel has the schema of TOPICS and one message per kept sample (the world
    once), stamped with the run's time; the JSON series carry the logged numbers exactly;
    each follower's ellipsoid sits at its logged position with diameters D_s (1, 1, l); the
    hull's edges join leaders; the scenario and metrics travel along."""
    result = paper_runs["paper-ecbf"]
    path, count = export_mcap(result, tmp_path / "run.mcap", rate_hz=20.0)
    t = np.asarray(result["t"])
    kept = sample_indices(t, 20.0)
    assert count == len(kept) and kept[-1] == len(t) - 1
    summary, messages, attachments, metadata = _read(path)
    schemas = {summary.channels[c].topic: summary.schemas[summary.channels[c].schema_id].name
               for c in summary.channels}  # fmt: skip
    assert schemas == {topic: schema for topic, (_, schema) in TOPICS.items()}
    assert _counts(summary) == {topic: 1 if topic == "/world" else len(kept) for topic in TOPICS}

    safety = [(time, m) for topic, time, m in messages if topic == "/safety"]
    assert [time for time, _ in safety] == [round(t[k] * 1e9) for k in kept]
    margin = np.asarray(result["pair_margin"])[kept]
    assert np.array_equal([m["pair_margin_m"] for _, m in safety], margin)
    assert np.array_equal([m["min_margin_m"][0] for _, m in safety], margin.min(axis=1))
    inputs = [m for topic, _, m in messages if topic == "/inputs"]
    u, un = np.asarray(result["u"])[kept], np.asarray(result["u_nominal"])[kept]
    assert np.array_equal([m["u_m_s2"] for m in inputs], u.reshape(len(kept), -1))
    assert np.allclose([m["filter_change_m_s2"] for m in inputs], np.linalg.norm(u - un, axis=-1))
    flags = [m["modified"] for topic, _, m in messages if topic == "/filter"]
    assert np.array_equal(flags, np.asarray(result["qp_modified"])[kept].astype(float))

    scale, ds = result.params["downwash_scale"], result.params["safe_distance_m"]
    x, p = np.asarray(result["x"])[kept], np.asarray(result["leader_p"])[kept]
    teams = [m for topic, _, m in messages if topic == "/team"]
    for k in (0, len(kept) // 2, len(kept) - 1):
        entities = {e.id: e for e in teams[k].entities}
        for i in range(3):
            shell = entities[f"follower_{i + 1}"].spheres[0]
            assert np.allclose(_xyz(shell.pose.position), x[k, i])
            assert np.allclose(_xyz(shell.size), ds * np.array([1.0, 1.0, scale]))
        edges = np.array([_xyz(q) for q in entities["leader_hull"].lines[0].points])
        assert len(edges) and all(np.min(np.linalg.norm(p[k] - e, axis=1)) < 1e-9 for e in edges)
    assert attachments["scenario.toml"].decode() == result.scenario_text
    assert json.loads(attachments["metrics.json"])["status"] == result.metrics["status"]
    assert metadata["safehull"]["scenario_name"] == result.scenario_name


def _synthetic(params_extra=None, samples=6, attitude=False) -> Result:
    """A small hand-made result (3 followers, 3 leaders) for the geometry checks."""
    rng = np.random.default_rng(7)
    t = np.arange(samples) * 0.1
    x = rng.uniform(-3, 3, (samples, 3, 3)) + [0, 0, 5]
    x[1, 1] = np.nan  # follower 2 diverged at sample 1
    arrays = {"t": t, "x": x, "leader_p": rng.uniform(-6, 6, (samples, 3, 3)),
              "pair_margin": rng.uniform(-0.5, 2, (samples, 3))}  # fmt: skip
    arrays["pair_margin"][2, 0] = np.inf
    if attitude:
        arrays["attitude"] = np.array(
            [
                [
                    rotation_about(a / np.linalg.norm(a), np.linalg.norm(a))
                    for a in rng.normal(size=(3, 3))
                ]
                for _ in t
            ]
        )
    params = {"n_followers": 3, "n_leaders": 3, "safe_distance_m": 0.8, "downwash_scale": 2.0,
              "walls": [], "obstacles": [], **(params_extra or {})}  # fmt: skip
    return Result("synthetic", "", arrays, {"status": "ok"}, params)


def test_walls_and_obstacles_are_placed_where_the_scenario_puts_them(tmp_path):
    walls = [
        {"normal": [1.0, 1.0, 0.0], "offset_m": 4.0},
        {"start": [0.0, 0.0], "end": [3.0, 4.0], "thickness_m": 0.4},
    ]
    obstacles = [{"kind": "cylinder", "center": [2.0, -1.0, 0.0], "radius_m": 0.5},
                 {"kind": "sphere", "center": [-2.0, 1.0, 3.0], "radius_m": 0.7}]  # fmt: skip
    result = _synthetic({"walls": walls, "obstacles": obstacles})
    path, _ = export_mcap(result, tmp_path / "w.mcap")
    _, messages, _, _ = _read(path, topics=["/world"])
    (world,) = [m for _, _, m in messages]
    e = {x.id: x for x in world.entities}
    assert set(e) == {"wall_1", "wall_2", "obstacle_1", "obstacle_2"}
    lo, hi = scene_bounds(result)
    slab = e["wall_1"].cubes[0]
    n = np.array([1.0, 1.0, 0.0]) / np.sqrt(2)
    assert np.isclose(_xyz(slab.pose.position) @ n, 4.0 / np.sqrt(2))  # on the plane
    assert np.allclose(_rotation(slab.pose.orientation) @ [0, 0, 1], n)  # thin along n
    box = e["wall_2"].cubes[0]
    assert np.allclose(_xyz(box.pose.position)[:2], [1.5, 2.0])
    assert np.allclose(_rotation(box.pose.orientation) @ [1, 0, 0], [0.6, 0.8, 0])
    assert np.allclose(_xyz(box.size), [5.4, 0.4, hi[2] - lo[2]])
    cyl = e["obstacle_1"].cylinders[0]
    assert np.allclose(_xyz(cyl.pose.position), [2.0, -1.0, 0.5 * (lo[2] + hi[2])])
    assert np.allclose(_xyz(cyl.size), [1.0, 1.0, hi[2] - lo[2]])
    ball = e["obstacle_2"].spheres[0]
    assert np.allclose(_xyz(ball.pose.position), [-2.0, 1.0, 3.0])
    assert np.allclose(_xyz(ball.size), [1.4] * 3)


def test_frames_carry_the_attitude_and_a_lost_follower_is_left_out(tmp_path):
    result = _synthetic(attitude=True)
    path, count = export_mcap(result, tmp_path / "a.mcap", rate_hz=None)
    assert count == 6
    _, messages, _, _ = _read(path)
    tf = [m for topic, _, m in messages if topic == "/tf"]
    R = result["attitude"]
    for k in (0, 3):
        frames = {f.child_frame_id: f for f in tf[k].transforms}
        for i in range(3):
            assert np.allclose(_rotation(frames[f"follower_{i + 1}"].rotation), R[k, i])
            assert np.allclose(_xyz(frames[f"follower_{i + 1}"].translation), result["x"][k, i])
        assert {f"leader_{j}" for j in (1, 2, 3)} <= set(frames)
    team1 = [m for topic, _, m in messages if topic == "/team"][1]
    assert "follower_2" not in {e.id for e in team1.entities}
    poses1 = [m for topic, _, m in messages if topic == "/followers/poses"][1]
    assert len(poses1.poses) == 3 and np.isnan(poses1.poses[1].position.x)
    lost = {e.id: e for e in team1.entities}["follower_1"].spheres[0].color
    assert (result["pair_margin"][1, 0] < 0) == (lost.r == 1.0 and lost.a == 0.45)
    safety2 = [m for topic, _, m in messages if topic == "/safety"][2]
    assert safety2["pair_margin_m"][0] is None  # inf: JSON has none
    assert safety2["min_margin_m"] == [min(result["pair_margin"][2, 1:])]


def _cloud(message) -> np.ndarray:
    """A /followers/points message as (points, fields) float32."""
    assert [f.name for f in message.fields] == list(POINT_FIELDS)
    assert message.point_stride == 4 * len(POINT_FIELDS)
    return np.frombuffer(message.data, dtype="<f4").reshape(-1, len(POINT_FIELDS))


def test_the_followers_as_points_and_a_large_team_by_points_alone(tmp_path):
    """/followers/points holds each follower's position, margin and number (float32); past
    ENTITY_FOLLOWERS followers the scene, frames and poses leave the followers to it."""
    small = _synthetic(samples=3)
    path, _ = export_mcap(small, tmp_path / "s.mcap", rate_hz=None)
    _, messages, _, _ = _read(path, topics=["/followers/points"])
    for k, (_, _, message) in enumerate(messages):
        cloud = _cloud(message)
        finite = np.all(np.isfinite(small["x"][k]), axis=1)
        assert np.allclose(cloud[:, :3], small["x"][k][finite], atol=1e-5)
        assert np.array_equal(cloud[:, 4], np.arange(1, 4)[finite])
        margin = small["pair_margin"][k][finite]
        assert np.allclose(cloud[:, 3], np.where(np.isfinite(margin), margin, np.nan),
                           atol=1e-6, equal_nan=True)  # fmt: skip
    n = ENTITY_FOLLOWERS + 50
    rng = np.random.default_rng(3)
    arrays = {
        "t": np.arange(4) * 0.1,
        "x": rng.uniform(-20, 20, (4, n, 3)),
        "leader_p": rng.uniform(-30, 30, (4, 4, 3)),
        "pair_margin": rng.uniform(0, 1, (4, n)),
    }
    large = Result("large", "", arrays, {"status": "ok"},
                   {"n_followers": n, "safe_distance_m": 1.0, "downwash_scale": 1.5})  # fmt: skip
    path, _ = export_mcap(large, tmp_path / "l.mcap", rate_hz=None)
    summary, messages, _, _ = _read(path, topics=["/team", "/tf", "/followers/points"])
    assert "/followers/poses" not in _counts(summary)
    for topic, _, message in messages:
        if topic == "/team":
            assert {e.id for e in message.entities} == {"leaders", "leader_hull"}
        elif topic == "/tf":
            assert {f.child_frame_id for f in message.transforms} == {f"leader_{j}" for j in
                                                                       range(1, 5)}  # fmt: skip
        else:
            assert len(_cloud(message)) == n


def test_sample_indices_keep_every_kth_and_the_last():
    t = np.arange(1001) * 0.01
    kept = sample_indices(t, 30.0)
    assert np.array_equal(kept[:-1], np.arange(0, 1001, 3)[: len(kept) - 1])
    assert kept[-1] == 1000 and np.all(np.diff(kept) >= 1)
    assert np.array_equal(sample_indices(t, None), np.arange(1001))
    assert np.array_equal(sample_indices(t, 1000.0), np.arange(1001))
    assert len(sample_indices(np.zeros(0), 30.0)) == 0


def test_export_command(paper_runs, tmp_path, capsys):
    run = paper_runs["paper-nominal"].save(tmp_path / "nominal")
    assert main(["export", str(run), "--mcap", "--rate-hz", "5"]) == 0
    summary, _, _, _ = _read(run / "run.mcap", topics=["/world"])
    assert _counts(summary)["/team"] == len(sample_indices(paper_runs["paper-nominal"]["t"], 5.0))
    assert "run.mcap" in capsys.readouterr().out
    assert main(["export", str(run)]) == 2
    assert "--mcap" in capsys.readouterr().err
    assert main(["export", str(tmp_path / "missing"), "--mcap"]) == 2
    assert main(["export", str(run), "--mcap", "--rate-hz", "-1"]) == 2
    assert sorted(p.name for p in run.iterdir() if p.name.startswith(".")) == []


class FoxgloveClient:
    """A Foxglove WebSocket client (the protocol foxglove-sdk serves): the advertised
    channels, a subscription, and the binary message frames (op 1: subscription id u32,
    log time u64, payload)."""

    def __init__(self, url: str, topics: set[str]):
        self.url, self.topics = url, topics

    def __enter__(self):
        self.ws = connect(self.url, subprotocols=["foxglove.sdk.v1"], open_timeout=30)
        self.ws.__enter__()
        self.channels = {}
        while not self.topics <= {c["topic"] for c in self.channels.values()}:
            message = json.loads(self.ws.recv(timeout=30))
            if message["op"] == "advertise":
                self.channels.update({c["id"]: c for c in message["channels"]})
        return self

    def __exit__(self, *exc):
        self.ws.__exit__(*exc)

    def subscribe(self, topics) -> None:
        ids = [cid for cid, c in self.channels.items() if c["topic"] in topics]
        self.topic_of = {k: self.channels[cid]["topic"] for k, cid in enumerate(ids)}
        subscriptions = [{"id": k, "channelId": cid} for k, cid in enumerate(ids)]
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))

    def messages(self, until):
        """(topic, log time, payload) of binary frames until ``until(received)`` is true."""
        out = []
        while not until(out):
            frame = self.ws.recv(timeout=30)
            if isinstance(frame, bytes) and frame[0] == 1:
                sub, stamp = struct.unpack_from("<IQ", frame, 1)
                out.append((self.topic_of[sub], stamp, frame[13:]))
        return out


def test_a_run_plays_back_live_to_a_foxglove_client():
    """The live view advertises every channel with its schema; a subscribed client gets
    each sample of the replay in order, with the run's numbers."""
    result = _synthetic(samples=40)
    view = result_view(result, "127.0.0.1", 0)
    try:
        with FoxgloveClient(view.url, set(TOPICS)) as client:
            advertised = {c["topic"]: c["schemaName"] for c in client.channels.values()}
            assert advertised == {topic: schema for topic, (_, schema) in TOPICS.items()}
            client.subscribe({"/safety", "/team"})
            assert view.wait_for_subscriptions({"/safety", "/team"}, 30)
            sent = []
            player = threading.Thread(target=lambda: sent.append(replay(result, view, 20.0)))
            player.start()
            got = client.messages(lambda out: sum(t == "/safety" for t, _, _ in out) == 40)
            player.join(60)
    finally:
        view.close()
    assert sent == [40]
    safety = [(stamp, json.loads(p)) for topic, stamp, p in got if topic == "/safety"]
    assert [m["t_s"] for _, m in safety] == list(result["t"])
    stamps = np.array([s for s, _ in safety])
    assert np.allclose(np.diff(stamps), 0.1e9)  # the run's time axis, on the wall clock
    margin = np.where(np.isfinite(result["pair_margin"]), result["pair_margin"], np.nan)
    listed = np.array([[np.nan if v is None else v for v in m["pair_margin_m"]] for _, m in safety])
    assert np.array_equal(listed, margin, equal_nan=True)


def test_a_flight_streams_its_ticks_with_margins_from_the_positions():
    """The station's publisher: at most rate_hz ticks a second, each with the pair margin
    ||Lambda^-1 x_ij|| - D_s computed from the measured positions, the commands, and the
    infeasible flags of the log's QP status."""
    params = {"n_followers": 2, "safe_distance_m": 1.0, "downwash_scale": 2.0}
    view = LiveView(params, (np.full(3, -5.0), np.full(3, 5.0)), "127.0.0.1", 0)
    metric = np.array([1.0, 1.0, 0.25])
    publisher = FlightPublisher(view, lambda t: np.array([[0, 0, t], [1, 0, t], [0, 1, t]]),
                                metric, 1.0, rate_hz=10.0)  # fmt: skip
    log = types.SimpleNamespace(t=[], x=[], u=[], u_nominal=[], modified=[], status=[])
    try:
        with FoxgloveClient(view.url, {"/safety", "/filter"}) as client:
            client.subscribe({"/safety", "/filter"})
            assert view.wait_for_subscriptions({"/safety", "/filter"}, 30)
            for k, t in enumerate([0.0, 0.05, 0.1, 0.2]):
                log.t.append(t)
                log.x.append(np.array([[0.0, 0.0, 1.0], [0.3 * k, 0.0, 1.0 + 2.0 * k]]))
                log.u.append(np.zeros((2, 3)))
                log.u_nominal.append(np.ones((2, 3)))
                log.modified.append(np.array([True, False]))
                log.status.append(np.array([-1 if k == 3 else 0, k % 2]))  # -1: not flown
                publisher(log)
            got = client.messages(lambda out: len(out) == 2 * publisher.sent)
    finally:
        view.close()
    assert publisher.sent == 3  # 0.05 s is within 1/rate_hz of 0.0
    safety = [json.loads(p) for topic, _, p in got if topic == "/safety"]
    assert [m["t_s"] for m in safety] == [0.0, 0.1, 0.2]
    for m, k in zip(safety, (0, 2, 3), strict=True):
        d = np.array([0.3 * k, 0.0, 2.0 * k])
        expected = np.sqrt(d @ (metric * d)) - 1.0
        assert np.allclose(m["pair_margin_m"], [expected, expected])
        assert m["nearest_follower"] == [2, 1]
    filters = [json.loads(p) for topic, _, p in got if topic == "/filter"]
    assert [m["infeasible"] for m in filters] == [[0, 0], [0, 0], [0, 1]]


def test_a_failing_tick_observer_is_dropped_and_the_flight_goes_on():
    from safehull.station.station import GroundStation

    events = []

    def broken(log):
        raise RuntimeError("port closed")

    station = types.SimpleNamespace(on_tick=broken, log=None,
                                    event=lambda who, text: events.append(text))  # fmt: skip
    GroundStation._observe_tick(station)
    assert station.on_tick is None
    assert "port closed" in events[0] and "flight goes on" in events[0]


def test_run_with_foxglove_plays_the_saved_run_to_a_client(tmp_path):
    """`safehull run ... --foxglove 127.0.0.1:0`: the run is written first, then served;
    it plays once a client subscribes and the command ends with the run's status."""
    import re
    import subprocess
    import sys

    from safehull.results.result import load_result

    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "safehull", "run", "paper-ecbf", "--set", "time.horizon_s=4",
         "--no-figures", "--quiet", "--out", str(out), "--foxglove", "127.0.0.1:0",
         "--foxglove-speed", "8"],
        stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    url = None
    for line in proc.stderr:  # the address, once the run is written and the server is up
        found = re.search(r"ws://127\.0\.0\.1:\d+", line)
        if found:
            url = found.group(0)
            break
    assert url, proc.stderr.read()
    assert (out / "result.h5").exists()  # written before it is served
    t = load_result(out)["t"]
    expected = len(sample_indices(t, 30.0))
    with FoxgloveClient(url, set(TOPICS)) as client:
        client.subscribe({"/safety"})
        got = client.messages(lambda received: len(received) == expected)
    rest = proc.stderr.read()
    assert proc.wait(timeout=60) == 0, rest
    assert f"played {expected} samples" in rest
    assert [json.loads(p)["t_s"] for _, _, p in got] == [float(t[k]) for k in
                                                         sample_indices(t, 30.0)]  # fmt: skip
