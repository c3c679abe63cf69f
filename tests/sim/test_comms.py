"""The simulator's link and measurement model (safehull.sim.comms)."""

from __future__ import annotations

import math

import numpy as np
import pytest

import safehull
from safehull.config.errors import ScenarioError
from safehull.config.schema import CommsConfig
from safehull.scenario.safety import link_settings
from safehull.sim import comms
from safehull.sim.counters import C_MESSAGE_AGE_MAX, C_STALE_LINK_READS, N_COUNTERS


def _model(n=4, control_dt=0.01, **kw):
    return comms.make_comms(link_settings(CommsConfig(**kw)), n, control_dt, seed=7)


def _reference_newest(model, now, sender, receiver):
    """The rule of the module docstring, written out plainly: the newest sent sample
    within the kept window that was not lost and whose delay has passed; sample 0 is
    known; nothing in the window: the oldest kept (stale)."""
    window = model.history.shape[0]
    oldest = max(0, now - window + 1)
    for sent in range(now, oldest - 1, -1):
        if sent == 0:
            return sent, False
        lost = model.loss > 0 and comms.uniform(model.seed, 1, sent, sender, receiver) < model.loss
        delay = model.delay
        if model.jitter > 0:
            delay += model.jitter * (2 * comms.uniform(model.seed, 2, sent, sender, receiver) - 1)
        if not lost and (now - sent) * model.control_dt >= delay - 1e-9 * model.control_dt:
            return sent, False
    return oldest, True


@pytest.mark.parametrize(
    "kw",
    [
        {"delay_s": 0.03},
        {"delay_s": 0.025},  # between samples: waits for the next one
        {"loss": 0.4},
        {"delay_s": 0.02, "jitter_s": 0.015, "loss": 0.3},
        {"loss": 0.9, "hold_s": 0.02},  # a short window: stale reads
    ],
)
def test_newest_message_follows_the_rule(kw):
    model = _model(**kw)
    counters = np.zeros(N_COUNTERS)
    stale = 0
    for now in range(0, 400):
        for sender, receiver in ((0, 1), (1, 0), (2, 3), (3, 1)):
            got = comms.newest_message(model, now, sender, receiver, counters)
            want, was_stale = _reference_newest(model, now, sender, receiver)
            assert got == want, (now, sender, receiver)
            stale += was_stale
    assert counters[C_STALE_LINK_READS] == stale
    assert (stale > 0) == (kw.get("hold_s", 1.0) < 0.05)
    if kw == {"delay_s": 0.025}:  # 2.5 periods: used 3 periods late, never earlier
        assert counters[C_MESSAGE_AGE_MAX] == pytest.approx(0.03)


def test_loss_and_jitter_draws_have_their_distributions():
    """Counter-based draws: loss frequency p, uniform moments, standard normal moments,
    and a message's age under loss p without delay geometric: P(age >= a) = p^a."""
    seed = np.uint64(11)
    u = np.array([comms.uniform(seed, 1, k, 3, 5) for k in range(20000)])
    assert abs(u.mean() - 0.5) < 0.01 and abs(u.var() - 1 / 12) < 0.003
    assert abs(np.mean(u < 0.3) - 0.3) < 4 * math.sqrt(0.3 * 0.7 / u.size)
    z = np.array([comms.normal(seed, 3, k, 2, 1) for k in range(20000)])
    assert abs(z.mean()) < 0.03 and abs(z.std() - 1) < 0.02 and abs(np.mean(z**3)) < 0.08
    model = _model(loss=0.5, hold_s=1.0)
    counters = np.zeros(N_COUNTERS)
    ages = np.array([50 - comms.newest_message(model, 50 + k, 0, 1, counters) + k
                     for k in range(4000)])  # fmt: skip
    for a in (1, 2, 3):
        assert abs(np.mean(ages >= a) - 0.5**a) < 4 * math.sqrt(0.5**a / ages.size) + 0.01


def test_deliver_fills_what_the_follower_reads_from_the_history():
    """deliver() writes each neighbour's and sensed follower's row from the sample its
    newest message is from, and the follower's own row from its measurement now."""
    scenario = safehull.load_scenario("paper-ecbf")
    team = scenario.controller
    model = _model(n=3, delay_s=0.02, loss=0.3)
    w = model.history.shape[0]
    for s in range(w):  # a recognisable history: value = 100 sample + follower
        for j in range(3):
            model.history[s, j, :] = 100 * s + j
    ptr, index = np.array([0, 2, 4, 6]), np.array([1, 2, 0, 2, 0, 1])
    bus = np.full((3, 3), -1.0)
    now = 57
    counters = np.zeros(N_COUNTERS)
    comms.deliver(model, now, 1, team, ptr, index, bus, bus, bus, counters)
    for j in (0, 2):
        sent, _ = _reference_newest(model, now, j, 1)
        np.testing.assert_array_equal(model.inbox_x[j], 100 * (sent % w) + j)
        np.testing.assert_array_equal(model.inbox_vhat[j], 100 * (sent % w) + j)
        assert model.inbox_age[j] == (now - sent) * model.control_dt  # the rows' age
    np.testing.assert_array_equal(model.inbox_x[1], -1.0)
    assert model.inbox_age[1] == 0.0


def test_ideal_links_and_a_delay_below_the_tolerance_give_the_same_run():
    """The delivered path (a delay far below a sample) equals the ideal bus bit for bit:
    the model adds nothing of its own; one control period of delay changes the run, and
    its oldest message is exactly that old."""
    over = {"time.horizon_s": 20.0}
    ideal = safehull.simulate(safehull.load_scenario("paper-ecbf", over))
    routed = safehull.simulate(
        safehull.load_scenario("paper-ecbf", {**over, "comms.delay_s": 1e-13})
    )
    for name in ideal.arrays:
        assert np.array_equal(ideal[name], routed[name]), name
    assert routed.metrics["message_age_max_s"] == 0.0
    late = safehull.simulate(safehull.load_scenario("paper-ecbf", {**over, "comms.delay_s": 0.01}))
    assert not np.array_equal(ideal["u"], late["u"])
    assert late.metrics["message_age_max_s"] == pytest.approx(0.01, abs=1e-12)
    assert late.metrics["stale_link_reads"] == 0


def test_noise_is_on_the_measurement_not_on_the_truth():
    """With measurement noise the logged state stays the plant's true state (smooth):
    its position's second difference is that of a bounded acceleration, while the
    commands, computed from noisy measurements, change from sample to sample."""
    over = {"time.horizon_s": 10.0, "time.log_dt_s": 0.01}
    noisy = safehull.simulate(safehull.load_scenario("paper-ecbf", {
        **over, "comms.position_noise_m": 0.05, "comms.velocity_noise_m_s": 0.05}))  # fmt: skip
    ideal = safehull.simulate(safehull.load_scenario("paper-ecbf", over))
    x = np.asarray(noisy["x"])
    accel = np.abs(np.diff(x, 2, axis=0)).max() / 0.01**2
    assert accel < 2 * max(noisy.params["alpha"]) + 10.0  # a 0.05 m jitter would be ~1000
    du_noisy = np.abs(np.diff(noisy["u"], axis=0)).mean()
    du_ideal = np.abs(np.diff(ideal["u"], axis=0)).mean()
    assert du_noisy > 3 * du_ideal


def test_lossy_links_in_a_sweepable_run_are_counted_and_a_short_hold_warns():
    sc = safehull.load_scenario("paper-ecbf", {"time.horizon_s": 10.0, "comms.loss": 0.8,
                                               "comms.hold_s": 0.02})  # fmt: skip
    m = safehull.simulate(sc).metrics
    assert m["stale_link_reads"] > 0
    assert any("comms.hold_s" in w for w in m["warnings"])
    assert m["message_age_max_s"] >= 0.02


def test_a_history_too_large_is_refused_naming_the_key():
    with pytest.raises(ScenarioError, match=r"comms\.hold_s.*GiB"):
        safehull.load_scenario("swarm-1000", {"comms.loss": 0.1, "comms.hold_s": 200.0})
    with pytest.raises(ScenarioError, match=r"comms\.loss"):
        safehull.load_scenario("paper-ecbf", {"comms.loss": 1.0})


def test_rows_on_stale_messages_say_what_they_give_up():
    """A run whose safety rows read delayed messages warns that Lemma 2.5 assumes the
    neighbours' states now, unless comms.stale_rows = "robust" keeps the guarantee; the
    metrics say which rows the run used."""
    base = {"time.horizon_s": 2.0, "comms.delay_s": 0.05}
    plain = safehull.simulate(safehull.load_scenario("paper-ecbf", base)).metrics
    robust = safehull.simulate(
        safehull.load_scenario("paper-ecbf", base | {"comms.stale_rows": "robust"})
    ).metrics
    assert plain["stale_rows"] == "as_received" and robust["stale_rows"] == "robust"
    assert plain["message_age_max_s"] >= 0.05 and robust["message_age_max_s"] >= 0.05
    assert any("Lemma 2.5" in w and "as_received" in w for w in plain["warnings"])
    assert not any("Lemma 2.5" in w for w in robust["warnings"])
