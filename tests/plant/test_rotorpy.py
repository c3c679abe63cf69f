"""safehull's rigid body against RotorPy, a simulator nobody on this project wrote.

Skipped with a reason when the optional extra is missing; CI installs it."""

import numpy as np
import pytest

pytest.importorskip("rotorpy", reason="RotorPy not installed: pip install 'safehull[rotorpy]'")

from safehull.plant.rigid_body import (  # noqa: E402
    attitude_control,
    make_rigid_scratch,
    step_rigid_rk4,
)
from safehull.plant.rotorpy_plant import (  # noqa: E402
    ROTORPY_GRAVITY,
    RotorPyFleet,
    rotorpy_parameter_set,
    vehicle_from_rotorpy,
)


def _command(t, mass):
    """A thrust and attitude sequence that keeps the vehicle busy on every axis."""
    roll = np.radians(10) * np.sin(1.3 * t)
    pitch = np.radians(8) * np.sin(0.9 * t + 1.0)
    yaw = 0.4 * np.sin(0.5 * t)
    cr, sr, cp, sp, cy, sy = (
        np.cos(roll),
        np.sin(roll),
        np.cos(pitch),
        np.sin(pitch),
        np.cos(yaw),
        np.sin(yaw),
    )
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    thrust = mass * ROTORPY_GRAVITY * (1.02 + 0.08 * np.sin(2.0 * t))
    return thrust, Rz @ Ry @ Rx


def test_rigid_body_agrees_with_rotorpy_within_1cm_over_10s():
    quad = rotorpy_parameter_set("hummingbird")
    vp = vehicle_from_rotorpy(quad)
    dt, steps = 0.002, 5000
    start = np.array([0.0, 0.0, 5.0])
    fleet = RotorPyFleet(quad, start[None, :], aero=False)  # RotorPy's default integrator
    x, v, R, omega = start.copy(), np.zeros(3), np.eye(3), np.zeros(3)
    rotors = np.full(4, fleet.states[0]["rotor_speeds"][0])
    cmd, e_R, ws = np.zeros(4), np.zeros(3), make_rigid_scratch()
    gravity, zero = np.array([0.0, 0.0, -ROTORPY_GRAVITY]), np.zeros(3)
    worst = 0.0
    for k in range(steps):
        thrust, R_d = _command(k * dt, vp.mass)
        attitude_control(R, omega, R_d, thrust, vp, e_R, cmd)
        step_rigid_rk4(x, v, R, omega, rotors, cmd, vp, gravity, zero, zero, zero, zero, dt, ws)
        fleet.step([thrust], R_d[None], dt)
        worst = max(worst, float(np.linalg.norm(fleet.positions()[0] - x)))
    travelled = np.linalg.norm(x - start)
    assert travelled > 5.0  # the sequence really moves the vehicle
    assert worst < 1e-3  # measured: 9 um; the issue asks for 1 cm
    np.testing.assert_allclose(fleet.attitudes()[0], R, atol=1e-4)


HUMMINGBIRD_AS_VEHICLE = {
    "plant": "rigid_body",
    "rotorpy": None,
    "vehicle": {
        "inertia": [3.65e-3, 3.68e-3, 7.03e-3],
        "arm_length_m": 0.17,
        "rotor_directions": [1, -1, 1, -1],
        "k_thrust": 5.57e-06,
        "k_moment": 1.36e-07,
        "rotor_speed_min": 0.0,
        "rotor_speed_max": 1500.0,
        "motor_tau_s": 0.005,
        "kp_att": 544.0,
        "kd_att": 46.64,
        "tilt_max_deg": 35.0,
    },
}


def _without_none(overrides):
    return {k: v for k, v in overrides.items() if v is not None}


def test_case2_on_rotorpy_matches_the_rigid_body_in_closed_loop():
    """The same controller on RotorPy and on safehull's rigid body with RotorPy's
    Hummingbird parameters: safe on both, and the closed-loop trajectories agree."""
    import tomli_w

    import safehull

    horizon = {"time.horizon_s": 20.0}
    on_rotorpy = safehull.simulate(safehull.load_scenario("paper-ecbf-rotorpy", horizon))
    # The same resolved scenario with the plant swapped for our rigid body.
    data = safehull.load_scenario("paper-ecbf-rotorpy", horizon).config.model_dump(
        exclude_none=True
    )
    data["plant"] = "rigid_body"
    del data["rotorpy"]
    data["vehicle"] = _without_none(HUMMINGBIRD_AS_VEHICLE["vehicle"])
    scenario = safehull.scenario.parse_scenario(tomli_w.dumps(data), "hummingbird-rigid")
    on_rigid = safehull.simulate(scenario)
    for res in (on_rotorpy, on_rigid):
        assert res.metrics["collision_steps"] == 0
        assert res.metrics["max_input_violation"] == 0.0
    assert on_rotorpy.metrics["plant"] == "rotorpy"
    gap = np.abs(on_rotorpy["x"] - on_rigid["x"]).max(axis=(1, 2))
    # The opening transient saturates rotors, where the mixers differ (ours keeps roll and
    # pitch first, RotorPy clips each rotor): 4 cm. Afterwards within a few mm (measured 3.8).
    assert gap.max() < 0.05
    calm = (on_rotorpy["t"] > 2.0) & (on_rotorpy["t"] < 15.0)
    assert gap[calm].max() < 0.01, gap[calm].max()


def test_rotorpy_scenario_errors():
    import safehull
    from safehull.config.errors import ScenarioError

    with pytest.raises(ScenarioError, match="team.mass_kg"):
        safehull.load_scenario("paper-ecbf-rotorpy", {"team.mass_kg": 1.0})
    with pytest.raises(ScenarioError, match="rotorpy.aero"):
        safehull.load_scenario(
            "paper-ecbf-rotorpy",
            {"rotorpy.wind": {"kind": "ConstantWind", "args": {"wx": 1.0, "wy": 0.0, "wz": 0.0}}},
        )
    with pytest.raises(ScenarioError, match="no wind model"):
        safehull.load_scenario(
            "paper-ecbf-rotorpy", {"rotorpy.aero": True, "rotorpy.wind": {"kind": "Tornado"}}
        )
    with pytest.raises(ScenarioError, match="parameter set"):
        safehull.load_scenario("paper-ecbf-rotorpy", {"rotorpy.parameter_set": "no-such-quad"})


def test_rotorpy_wind_acts_and_parameters_can_be_overridden():
    import safehull
    from safehull.config.errors import ScenarioError

    base = {"time.horizon_s": 8.0, "rotorpy.aero": True}
    calm = safehull.simulate(safehull.load_scenario("paper-ecbf-rotorpy", base))
    windy = safehull.simulate(
        safehull.load_scenario(
            "paper-ecbf-rotorpy",
            {
                **base,
                "rotorpy.wind": {"kind": "ConstantWind", "args": {"wx": 4.0, "wy": 0.0, "wz": 0.0}},
            },
        )
    )
    late = calm["t"] > 4.0
    # RotorPy's drag in a +x wind: the ESO sees a +x disturbance the calm run does not.
    push = windy["delta_hat"][late, :, 0].mean() - calm["delta_hat"][late, :, 0].mean()
    assert push > 0.05
    assert windy.metrics["collision_steps"] == 0
    heavier = safehull.load_scenario(
        "paper-ecbf-rotorpy",
        {"rotorpy.overrides": {"mass": 0.6}, "team.mass_kg": 0.6, "time.horizon_s": 3.0},
    )
    assert heavier.vehicle.mass == 0.6
    res = safehull.simulate(heavier)
    # The fleet flies the heavier vehicle: hover thrust is m g.
    assert res["thrust"][-1].mean() == pytest.approx(0.6 * 9.81, rel=0.05)
    with pytest.raises(ScenarioError, match="rotorpy.overrides"):
        safehull.load_scenario("paper-ecbf-rotorpy", {"rotorpy.overrides": {"colour": 1.0}})
