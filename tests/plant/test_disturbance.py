import numpy as np
import pytest

from safehull.plant.disturbance import sinusoid_sum
from safehull.scenario.build import load_scenario


def test_paper_disturbance_bounds():
    d = load_scenario("paper-ecbf").disturbance
    assert d.bound() == pytest.approx(0.555, abs=5e-4)  # docs/design.md: Delta_bar
    assert d.rate_bound() == pytest.approx(0.570, abs=5e-4)  # docs/design.md: Delta-dot-bar
    t = np.linspace(0, 400, 400001)
    values = d.evaluate(t)
    assert np.linalg.norm(values, axis=-1).max() <= d.bound()
    rate = np.gradient(values, t, axis=0)
    assert np.linalg.norm(rate, axis=-1).max() <= d.rate_bound() + 1e-6
    # The paper disturbance, written out (docs/design.md), for follower 2.
    phi = np.array([1.3, 2.1, 0.7]) + np.array([0.0, 1.0, 2.0])
    expect = (
        np.array([0, 0, -0.15])
        + np.array([0.25, 0.25, 0.10]) * np.sin(np.array([0.7, 0.5, 0.9]) * 3.0 + phi)
        + np.array([0.08, 0.08, 0.05]) * np.sin(np.array([3.1, 2.3, 2.7]) * 3.0 + 2 * phi)
    )
    np.testing.assert_allclose(d.evaluate(np.array([3.0]))[0, 1], expect, atol=1e-15)


def test_random_process_seeded_rms_and_bounds():
    make = lambda seed: sinusoid_sum(  # noqa: E731
        4,
        random_rms=(0.3, 0.2, 0.1),
        random_band=(0.2, 3.0),
        random_components=32,
        rng=np.random.default_rng(seed),
    )
    a, b, c = make(7), make(7), make(8)
    np.testing.assert_array_equal(a.frequency, b.frequency)
    assert not np.array_equal(a.phase, c.phase)
    t = np.linspace(0, 3000, 300001)
    values = a.evaluate(t)
    rms = np.sqrt(np.mean(values**2, axis=0))
    np.testing.assert_allclose(rms, np.tile([0.3, 0.2, 0.1], (4, 1)), rtol=0.05)
    assert np.linalg.norm(values, axis=-1).max() <= a.bound()
    freq = a.frequency
    assert freq.min() >= 0.2 and freq.max() <= 3.0


def test_oscillator_tracks_the_exact_disturbance_over_a_long_run():
    from safehull.plant.disturbance import make_oscillator, oscillator_advance, oscillator_reset

    d = load_scenario("paper-ecbf", {"disturbance.random": {"rms": [0.2, 0.2, 0.1]}}).disturbance
    half = 0.5e-3
    osc = make_oscillator(d, half)
    oscillator_reset(d.frequency, d.phase, osc, 3.0)
    out = np.zeros((3, 3))
    steps = 200_000  # 100 s of half steps, longer than any chunk of the loop
    for k in range(1, steps + 1):
        oscillator_advance(d.constant, d.amplitude, osc, out)
        if k % 50_000 == 0:
            np.testing.assert_allclose(out, d.evaluate(np.array([3.0 + k * half]))[0], atol=1e-10)


FAN = {
    "position": [2.0, 20.0, 10.5],
    "direction": [-1.0, 0.2, 0.0],
    "strength": 0.5,
    "radius_m": 1.5,
    "onset_m": 0.7,
    "speed_bound_mps": 4.0,
    "gusts": [{"amplitude": 0.3, "frequency": 1.1}, {"amplitude": 0.1, "frequency": 3.3}],
}


def test_fan_bounds_along_random_paths(rng):
    from safehull.plant.disturbance import fan_bounds, total_disturbance

    scenario = load_scenario("paper-ecbf", {"disturbance": {"fan": FAN}})
    fan = scenario.fan
    bound, rate = fan_bounds(fan, 4.0)
    assert bound == pytest.approx(0.5 * 1.4)
    zero = load_scenario("paper-ecbf", {"disturbance": {}}).disturbance
    t = np.linspace(0, 20, 20001)
    worst_value, worst_rate = 0.0, 0.0
    for _ in range(30):
        start = np.array([2.0, 20.0, 10.5]) + rng.normal(size=3) * 2
        velocity = rng.normal(size=3)
        velocity *= rng.uniform(0, 4.0) / np.linalg.norm(velocity)
        path = start + t[:, None] * velocity
        values = total_disturbance(zero, fan, t, np.repeat(path[:, None, :], 3, axis=1))[:, 0]
        worst_value = max(worst_value, np.linalg.norm(values, axis=1).max())
        worst_rate = max(worst_rate, np.linalg.norm(np.gradient(values, t, axis=0), axis=1).max())
    assert worst_value <= bound
    assert worst_rate <= rate
    assert worst_value > 0.5 * bound  # the paths do go through the jet


def test_fan_in_closed_loop_keeps_the_eso_within_zeta1():
    """The compiled loop evaluates the fan where each follower is; the ESO's error bound
    zeta1 = 3 Delta-dot-bar / omega, with the fan's rate bound, must hold after T1."""
    import safehull

    res = safehull.simulate(
        load_scenario("paper-ecbf-smooth", {"disturbance.fan": FAN, "time.horizon_s": 40.0})
    )
    m = res.metrics
    assert np.abs(res["delta"][..., 0]).max() > 0.3  # the team flew through the jet
    assert m["eso_error_max_after_settle"] <= m["eso_error_bound"]
    assert m["collision_steps"] == 0
