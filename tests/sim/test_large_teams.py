"""Graphs and formations for large teams and the swarm-100 scenario."""

from __future__ import annotations

import numpy as np
import pytest

import safehull
from safehull.config.errors import ScenarioError
from safehull.graph.containment import GraphError
from safehull.graph.generators import generated_edges
from safehull.scenario.team import lattice_positions


def test_lattice_positions_exact():
    x = lattice_positions(5, 2.0, [1.0, 2.0, 3.0])  # 3 columns, 2 rows, centred
    want = [[-1, 1, 3], [1, 1, 3], [3, 1, 3], [-1, 3, 3], [1, 3, 3]]
    np.testing.assert_array_equal(x, np.array(want, float))
    y = lattice_positions(8, 1.0, [0.0, 0.0, 0.0], columns=2, layers=2)
    assert sorted(set(y[:, 2])) == [-0.5, 0.5] and len({tuple(p) for p in y}) == 8


def _pairs(edges, n):
    return {(int(a), int(b)) for a, b, *_ in edges if a <= n and b <= n}


def test_generated_follower_links(rng):
    line = np.column_stack([np.arange(6.0) ** 1.5, np.zeros(6), np.zeros(6)])
    leaders = np.array([[100.0, 0, 0]])
    assert _pairs(generated_edges("chain", line, leaders), 6) == {(i, i + 1) for i in range(1, 6)}
    assert (1, 6) in _pairs(generated_edges("ring", line, leaders), 6)
    # on a line with growing gaps, each point's nearest is its left neighbour (or right)
    k1 = _pairs(generated_edges("k_nearest", line, leaders, k=1), 6)
    assert k1 == {(1, 2), (2, 3), (3, 4), (4, 5), (5, 6)}
    x = rng.uniform(0, 10, size=(200, 3))
    got = _pairs(generated_edges("random_geometric", x, leaders, radius=1.5), 200)
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    want = {(i + 1, j + 1) for i in range(200) for j in range(i + 1, 200) if d[i, j] <= 1.5}
    assert got == want
    near = generated_edges("k_nearest", x, leaders, k=3, leader_links=2)
    leader_edges = [e for e in near if e[0] > 200]
    far = np.argsort(np.linalg.norm(x - leaders[0], axis=1))[:2] + 1
    assert sorted(e[1] for e in leader_edges) == sorted(far.tolist())


def test_barycentric_leader_weights_reproduce_the_start(rng):
    leaders = np.array([[5.0, 5, 0], [-5, 5, 0], [-5, -5, 0], [5, -5, 0], [0, 0, 3], [0, 0, -3]])
    x = rng.uniform(-2, 2, size=(50, 3)) * [1, 1, 0.5]
    edges = generated_edges("k_nearest", x, leaders, k=2, leader_weights="barycentric")
    weights = np.zeros((50, 6))
    for a, b, w in edges:
        if a > 50:
            weights[int(b) - 1, int(a) - 51] = w
    assert np.all(weights >= 0) and np.allclose(weights.sum(axis=1), 1.0)
    np.testing.assert_allclose(weights @ leaders, x, atol=1e-6)
    with pytest.raises(GraphError, match="outside the leaders' hull"):
        generated_edges("chain", np.array([[50.0, 0, 0]]), leaders, leader_weights="barycentric")


def test_an_edge_file_is_read_and_its_bad_lines_named(tmp_path):
    good = tmp_path / "edges.csv"
    good.write_text("from,to,weight\n4,1\n5,2, 0.5  # a comment\n1,2\n")
    assert generated_edges("file", None, None, path=good) == [[4, 1], [5, 2, 0.5], [1, 2]]
    bad = tmp_path / "bad.csv"
    bad.write_text("4,1\n5;2\n")
    with pytest.raises(GraphError, match="line 2"):
        generated_edges("file", None, None, path=bad)


def test_scenario_keys_for_large_teams_are_checked():
    with pytest.raises(ScenarioError) as err:
        safehull.load_scenario("swarm-100", {"team.initial_position": [[0.0, 0.0, 1.0]] * 100})
    assert any(key == "team.initial_position" for key, _ in err.value.problems)
    with pytest.raises(ScenarioError) as err:
        safehull.load_scenario("swarm-100", {"graph.generator.kind": "random_geometric"})
    assert any(key == "graph.generator.radius_m" for key, _ in err.value.problems)


def test_swarm_100_is_safe_and_contained():
    """100 followers, generated graph, radius-limited safety: no collision, no
    infeasible QP, no sensing overflow or speeding, x_d spread beyond D_s, and the team
    inside the leaders' hull at the end of its first 20 s."""
    from safehull.leaders import evaluate_leaders

    sc = safehull.load_scenario("swarm-100", {"time.horizon_s": 20.0})
    assert sc.n_followers == 100 and np.isfinite(sc.controller.sensing_radius)
    p, _, _ = evaluate_leaders(sc.maneuver, np.array([0.0]))
    x_d = sc.graph.weights @ p[0]
    assert np.linalg.norm(x_d - sc.initial_position, axis=1).max() < 1.0
    run = safehull.simulate(sc)
    m = run.metrics
    assert m["status"] == "ok" and m["collision_steps"] == 0 and m["min_safety_margin_m"] > 0
    assert m["qp_infeasible_steps"] == 0 and m["max_input_violation"] == 0.0
    assert m["sensing_overflow_ticks"] == 0 and m["sensing_speed_exceeded_ticks"] == 0
    assert m["hull_distance_max_m"] < 1e-6


def test_swarm_1000_loads_fast_and_its_start_is_safe():
    """A thousand followers: validation in seconds (T1's extreme eigenvalues by Lanczos),
    every list within room, and its first 3 s safe."""
    import time

    began = time.perf_counter()
    sc = safehull.load_scenario("swarm-1000", {"time.horizon_s": 3.0})
    assert sc.n_followers == 1000 and time.perf_counter() - began < 30.0
    m = safehull.simulate(sc).metrics
    assert m["status"] == "ok" and m["collision_steps"] == 0 and m["qp_infeasible_steps"] == 0
    assert m["sensing_overflow_ticks"] == 0 and m["min_safety_margin_m"] > 0.0


def test_the_compiled_loop_releases_the_gil():
    """While one thread is inside the compiled loop, another thread keeps executing Python
    bytecode at about its rate alone. Holding the GIL, the loop would let it run only
    between switch intervals (5 ms) around the call: a few per cent of the call's time."""
    import threading
    import time

    from safehull.sim import assemble, loop

    scenario = safehull.load_scenario("paper-ecbf", {"time.horizon_s": 300.0})
    clock, plant, world, team, state, log = assemble.setup(scenario)
    loop.run_steps(0, 0, clock, plant, world, team, state, log)  # compiled / loaded
    ticks, go, done = [0], threading.Event(), threading.Event()

    def count():
        go.wait()
        while not done.is_set():
            ticks[0] += 1

    counter = threading.Thread(target=count)
    counter.start()
    go.set()
    began, start_ticks = time.perf_counter(), ticks[0]
    time.sleep(0.2)  # the counter's rate with the main thread idle
    rate = (ticks[0] - start_ticks) / (time.perf_counter() - began)
    began, start_ticks = time.perf_counter(), ticks[0]
    loop.run_steps(0, clock.steps, clock, plant, world, team, state, log)
    during = (ticks[0] - start_ticks) / (time.perf_counter() - began)
    done.set()
    counter.join()
    assert during > 0.3 * rate, (during, rate)
