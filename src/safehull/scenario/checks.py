"""What only a whole scenario can tell: budgets of the run, the guarantee's safe start
(pairs, walls and obstacles), the vehicle and its attitude loop against the observers,
and the FTO's explicit step. Each check appends ``(key, reason)`` problems."""

from __future__ import annotations

import math

import numpy as np

from safehull.config.schema import RotorPyConfig, SafetyConfig, TimeConfig
from safehull.control.barriers import static_barrier_table, static_h_hdot
from safehull.control.ecbf import pair_barriers
from safehull.log_layout import RESULT_BYTES_PER_FOLLOWER, log_samples
from safehull.plant.rigid_body import VehicleParams, vehicle_params

#: Budgets checked before anything costly: plant steps, follower-steps, logged bytes.
MAX_STEPS = 10**8
MAX_FOLLOWER_STEPS = 10**10
MAX_LOG_BYTES = 8 * 2**30

#: Without a sensing radius the in-loop pair metrics and sensing lists are all pairs.
MAX_PAIRS = 5 * 10**6


def time_grid(
    tc: TimeConfig, n: int, problems, all_pairs: bool = True
) -> tuple[int, float, int, int] | None:
    """(steps, control_dt, control_every, log_every), checked against the budgets.

    None (with the problem recorded) when a budget is exceeded: nothing costly may follow.
    """
    ratio = tc.horizon_s / tc.dt_s
    if not math.isfinite(ratio) or ratio > MAX_STEPS:
        problems.append(
            (
                "time.dt_s",
                f"horizon_s / dt_s = {ratio:.3g} plant steps, above the budget of "
                f"{MAX_STEPS:.0e}: use a larger dt_s or a shorter horizon_s",
            )
        )
        return None
    steps = round(ratio)
    if steps < 1:
        problems.append(("time.horizon_s", f"shorter than one step of dt_s = {tc.dt_s}"))
        return None
    if n * steps > MAX_FOLLOWER_STEPS:
        problems.append(
            (
                "team.n_followers",
                f"{n} followers x {steps} steps = {n * steps:.3g} follower-steps, above the "
                f"budget of {MAX_FOLLOWER_STEPS:.0e}",
            )
        )
        return None
    pairs = n * (n - 1) // 2
    if all_pairs and pairs > MAX_PAIRS:
        problems.append(
            (
                "team.n_followers",
                f"{n} followers make {pairs:.3g} pairs; without safety.sensing_radius_m every "
                f"pair is checked every step, for at most {MAX_PAIRS:.0e} pairs (N <= 3162): "
                "set a sensing radius",
            )
        )
        return None
    if abs(steps * tc.dt_s - tc.horizon_s) > 1e-9 * tc.horizon_s:
        problems.append(("time.horizon_s", f"must be a whole number of dt_s = {tc.dt_s}"))
    control_dt = tc.control_dt_s if tc.control_dt_s is not None else tc.dt_s
    for key, value in (("time.control_dt_s", control_dt), ("time.log_dt_s", tc.log_dt_s)):
        if value > tc.horizon_s:
            problems.append((key, f"= {value:g} s is longer than horizon_s = {tc.horizon_s:g} s"))
            return None
    control_every = max(1, round(control_dt / tc.dt_s))
    if abs(control_every * tc.dt_s - control_dt) > 1e-9 * control_dt:
        problems.append(("time.control_dt_s", f"must be a whole multiple of dt_s = {tc.dt_s}"))
    log_every = max(1, round(tc.log_dt_s / tc.dt_s))
    if abs(log_every * tc.dt_s - tc.log_dt_s) > 1e-9 * tc.log_dt_s:
        problems.append(("time.log_dt_s", f"must be a whole multiple of dt_s = {tc.dt_s}"))
    if log_every % control_every:
        problems.append(
            (
                "time.log_dt_s",
                f"must be a whole multiple of control_dt_s = {control_dt} (logged commands "
                "are those of a control sample)",
            )
        )
    samples = log_samples(steps, log_every)
    log_bytes = samples * n * RESULT_BYTES_PER_FOLLOWER
    if log_bytes > MAX_LOG_BYTES:
        problems.append(
            (
                "time.log_dt_s",
                f"the log would hold {log_bytes / 2**30:.3g} GiB ({samples} samples), above "
                f"the budget of {MAX_LOG_BYTES / 2**30:.0f} GiB: log less often",
            )
        )
        return None
    return int(steps), float(control_dt), int(control_every), int(log_every)


#: What a start closing too fast breaks, by safety.method (the invariant set's p).
START_RULE = {
    "ecbf": "the ECBF (Lemma 2.5, docs/design.md erratum 14)",
    "hocbf": "the HOCBF (its start set psi_1(0) = h_dot(0) + g1 h(0) >= 0)",
    "bvc": "the cells' ECBF wall rows (the pair's Lemma 2.5 start, erratum 14)",
    "centralized": "the team's ECBF (Lemma 2.5, docs/design.md erratum 14)",
    "apf": "the potential fields",  # never asked: they have no invariant set
}


def unsafe_pair_starts(positions, velocities, metric, safe_distance, pole,
                       method="ecbf") -> list[tuple[str, str]]:  # fmt: skip
    """Pairs outside Lemma 2.5's invariant set at t = 0, in O(N log N + pairs near).

    The ECBF keeps h >= 0 only from a start where the free response of its linear system
    stays safe: h(0) >= 0 and, for real poles -p1, -p2 (p the larger), h_dot(0) + p h(0) >= 0
    (erratum 14). h of (48) is a squared distance, so only pairs closer than
    (V + sqrt(V^2 + p^2 D_s^2)) / p, V the largest closing speed, can fail: a k-d tree on
    Lambda^-1 x finds them.
    """
    from scipy.spatial import cKDTree

    scale = np.sqrt(metric)
    x = positions * scale
    w = velocities * scale
    closing = 2.0 * float(np.linalg.norm(w, axis=1).max(initial=0.0))
    if np.isfinite(pole):
        radius = (closing + np.sqrt(closing**2 + (pole * safe_distance) ** 2)) / pole
    else:  # no invariant set (potential fields): only a start inside
        radius = safe_distance
    pairs = cKDTree(x).query_pairs(radius * (1.0 + 1e-9) + 1e-12, output_type="ndarray")
    if len(pairs) == 0:
        return []
    i, j = np.ascontiguousarray(pairs[:, 0]), np.ascontiguousarray(pairs[:, 1])
    h, hdot = np.empty(len(i)), np.empty(len(i))
    pair_barriers(positions, velocities, i, j, metric, safe_distance, h, hdot)
    closing_too_fast = (hdot + pole * h < 0.0) if np.isfinite(pole) else np.zeros(len(h), bool)
    bad = np.nonzero((h < 0.0) | closing_too_fast)[0]
    order = bad[np.lexsort((j[bad], i[bad]))]
    out = []
    for k in order:
        a, b = int(i[k]) + 1, int(j[k]) + 1
        distance = float(np.sqrt(max(h[k] + safe_distance**2, 0.0)))
        if h[k] < 0.0:
            reason = (
                f"followers {a} and {b} start inside the unsafe set: ||Lambda^-1 x_ij|| = "
                f"{distance:.3f} m < D_s = {safe_distance} m (h(0) = {h[k]:.3g} m^2); the ECBF "
                "guarantee needs a safe start (Lemma 2.5)"
            )
        else:
            reason = (
                f"followers {a} and {b} start closing too fast for {START_RULE[method]}: "
                f"h(0) = {h[k]:.3g} m^2, h_dot(0) + {pole:g} h(0) = "
                f"{hdot[k] + pole * h[k]:.3g} m^2/s < 0; start slower or farther apart"
            )
        out.append(("team.initial_velocity" if h[k] >= 0.0 else "team.initial_position", reason))
    return out


def static_barriers(sc: SafetyConfig, metric, problems) -> np.ndarray:
    """The walls and obstacles as the controller's static table, checked."""
    walls = []
    for k, wall in enumerate(sc.walls):
        key = f"safety.walls[{k}]"
        half_space = wall.normal is not None or wall.offset_m is not None
        segment = wall.start is not None or wall.end is not None
        if half_space == segment:
            problems.append((key, "give either normal and offset_m, or start and end"))
        elif half_space:
            if wall.normal is None or wall.offset_m is None:
                problems.append((key, "a half-space needs both normal and offset_m"))
            elif not np.linalg.norm(wall.normal) > 0.0:
                problems.append((f"{key}.normal", "must not be zero"))
            else:
                walls.append(("half_space", wall.normal, wall.offset_m))
        elif wall.start is None or wall.end is None:
            problems.append((key, "a wall segment needs both start and end"))
        elif np.allclose(wall.start, wall.end):
            problems.append((f"{key}.end", "must differ from start"))
        else:
            walls.append(("segment", wall.start, wall.end, 0.5 * wall.thickness_m))
    obstacles = [(o.kind, o.center, o.radius_m) for o in sc.obstacles]
    return static_barrier_table(walls, obstacles, sc.safe_distance_m, metric)


def unsafe_barrier_starts(barriers, positions, velocities, pole, n_walls,
                          method="ecbf") -> list[tuple[str, str]]:  # fmt: skip
    """Followers that start inside a wall or an obstacle, or closing on one too fast for
    the ECBF (Lemma 2.5: h(0) >= 0 and h_dot(0) + p h(0) >= 0, as for pairs)."""
    out = []
    point, point_velocity = np.zeros(3), np.zeros(3)
    for i in range(positions.shape[0]):
        for b in range(barriers.shape[0]):
            h, hdot = static_h_hdot(barriers[b], positions[i], velocities[i], point, point_velocity)
            if h >= 0.0 and (not np.isfinite(pole) or hdot + pole * h >= 0.0):
                continue
            what = f"wall {b + 1}" if b < n_walls else f"obstacle {b - n_walls + 1}"
            if h < 0.0:
                reason = f"follower {i + 1} starts inside {what} (h(0) = {h:.3g})"
            else:
                reason = (
                    f"follower {i + 1} starts closing on {what} too fast for "
                    f"{START_RULE[method]}: h_dot(0) + {pole:g} h(0) = {hdot + pole * h:.3g} < 0"
                )
            key = "team.initial_position" if h < 0.0 else "team.initial_velocity"
            out.append((key, reason))
            if len(out) > 100:  # bounded: the message shows at most a few dozen anyway
                return out
    return out


def vehicle_model(cfg, control_dt, problems) -> tuple[VehicleParams | None, int]:
    """The rigid-body vehicle of a scenario, checked; (None, 1) for the translational plant."""
    if cfg.plant == "rotorpy":
        return rotorpy_vehicle(cfg, control_dt, problems), 1
    if cfg.rotorpy is not None:
        problems.append(("rotorpy", "only used with plant = 'rotorpy'"))
    vc = cfg.vehicle
    if cfg.plant != "rigid_body":
        if vc is not None:
            problems.append(("vehicle", "only used with plant = 'rigid_body'"))
        return None, 1
    if vc is None:
        problems.append(("vehicle", "required with plant = 'rigid_body' (inertia, rotors...)"))
        return None, 1
    dt = cfg.time.dt_s
    if cfg.time.integrator != "rk4":
        problems.append(
            ("time.integrator", "the rigid-body plant integrates with RK4 (RKMK4 on SO(3)) only")
        )
    attitude_dt = vc.attitude_dt_s if vc.attitude_dt_s is not None else dt
    attitude_every = max(1, round(attitude_dt / dt))
    if abs(attitude_every * dt - attitude_dt) > 1e-9 * attitude_dt:
        problems.append(("vehicle.attitude_dt_s", f"must be a whole multiple of dt_s = {dt}"))
    if attitude_dt > control_dt + 1e-12:
        problems.append(
            (
                "vehicle.attitude_dt_s",
                "the attitude loop must run at least as often as the position controller",
            )
        )
    d = vc.arm_length_m / np.sqrt(2.0)
    params = vehicle_params(
        mass=cfg.team.mass_kg,
        inertia=vc.inertia,
        rotor_xy=[[d, d], [d, -d], [-d, -d], [-d, d]],
        rotor_dir=vc.rotor_directions,
        k_thrust=vc.k_thrust,
        k_moment=vc.k_moment,
        rotor_speed_min=vc.rotor_speed_min,
        rotor_speed_max=vc.rotor_speed_max,
        motor_tau=vc.motor_tau_s,
        kp_att=vc.kp_att,
        kd_att=vc.kd_att,
        tilt_max=np.radians(vc.tilt_max_deg),
    )
    weight = cfg.team.mass_kg * cfg.team.gravity
    if params.thrust_max <= 1.2 * weight:
        problems.append(
            (
                "vehicle.rotor_speed_max",
                (
                    f"the rotors give at most {params.thrust_max:.2f} "
                    f"N for a weight of {weight:.2f} "
                    "N; a vehicle needs some 20 % or more above hover to be controllable"
                ),
            )
        )
    if vc.rotor_speed_min >= vc.rotor_speed_max:
        problems.append(("vehicle.rotor_speed_min", "must be below rotor_speed_max"))
    if params.thrust_min >= weight:
        problems.append(("vehicle.rotor_speed_min", "the idle thrust alone lifts the vehicle"))
    check_eso_below_attitude_loop(cfg, params, problems)
    if float(np.max(params.kd_att)) * attitude_dt >= 1.0:
        problems.append(
            (
                "vehicle.kd_att",
                (
                    "kd_att * attitude_dt = "
                    f"{float(np.max(params.kd_att)) * attitude_dt:.3g} >= 1: the "
                    "sampled attitude loop would be unstable; run it faster or lower the gain"
                ),
            )
        )
    return params, int(attitude_every)


def check_eso_below_attitude_loop(cfg, params: VehicleParams, problems) -> None:
    """An ESO faster than the attitude loop takes its lag for a disturbance and fights it
    (docs/plants.md: with omega = 20 rad/s against sqrt(kp_att) = 17 rad/s the rigid-body
    Case 2 drifts by tens of metres). Refuse omega > 0.7 sqrt(kp_att)."""
    attitude_bandwidth = float(np.sqrt(min(params.kp_att[0], params.kp_att[1])))
    omega_max = float(np.max(cfg.observers.eso_bandwidth))
    if omega_max > 0.7 * attitude_bandwidth:
        problems.append(
            (
                "observers.eso_bandwidth",
                (
                    f"= {omega_max:g} rad/s is not below the "
                    "attitude loop's bandwidth sqrt(kp_att) "
                    f"= {attitude_bandwidth:.1f} rad/s (limit 0.7 x): the ESO would take the "
                    "attitude lag for a disturbance and fight "
                    "it; lower the ESO bandwidth or raise "
                    "kp_att"
                ),
            )
        )


def rotorpy_vehicle(cfg, control_dt, problems) -> VehicleParams | None:
    """The vehicle of a RotorPy parameter set, checked against the scenario."""
    from safehull.plant.rotorpy_plant import (
        ROTORPY_GRAVITY,
        RotorPyMissingError,
        rotorpy_parameter_set,
        vehicle_from_rotorpy,
    )

    rc = cfg.rotorpy or RotorPyConfig()
    if cfg.vehicle is not None:
        problems.append(
            ("vehicle", "the rotorpy plant takes its vehicle from rotorpy.parameter_set")
        )
    try:
        quad = rotorpy_parameter_set(rc.parameter_set, rc.overrides)
    except RotorPyMissingError as exc:
        problems.append(("plant", str(exc)))
        return None
    except KeyError as exc:
        problems.append(("rotorpy.overrides", str(exc.args[0])))
        return None
    except ValueError as exc:
        problems.append(("rotorpy.parameter_set", str(exc)))
        return None
    if abs(cfg.team.gravity - ROTORPY_GRAVITY) > 1e-12:
        problems.append(("team.gravity", f"RotorPy's gravity is fixed at {ROTORPY_GRAVITY}"))
    if abs(cfg.team.mass_kg - quad["mass"]) > 1e-12:
        problems.append(
            (
                "team.mass_kg",
                f"= {cfg.team.mass_kg} but RotorPy's '{rc.parameter_set}' weighs {quad['mass']} kg",
            )
        )
    if rc.wind is not None:
        from safehull.plant.rotorpy_plant import rotorpy_wind

        try:
            rotorpy_wind(rc.wind.kind, rc.wind.args, 1)
        except (ValueError, TypeError) as exc:
            problems.append(("rotorpy.wind", str(exc)))
        if not rc.aero:
            problems.append(
                (
                    "rotorpy.wind",
                    "RotorPy's wind acts through its aerodynamics: set rotorpy.aero = true",
                )
            )
    params = vehicle_from_rotorpy(quad, np.radians(rc.tilt_max_deg))
    check_eso_below_attitude_loop(cfg, params, problems)
    return params


def check_fto_step(cfg, graph, maneuver, fto_initial, control_dt, problems) -> None:
    """Erratum 10: explicit Euler of k1 sig^a(e) needs a k1 lambda_max |e|^(a-1) dt < 1.

    |e| is bounded through the FTO's Lyapunov function (26): V_1 does not grow, so
    ||e|| <= lambda_max sqrt(lambda_max / lambda_min) ||v_tilde_d(0)|| per axis.
    """
    from safehull.leaders import evaluate_leaders

    oc = cfg.observers
    _, q0, _ = evaluate_leaders(maneuver, np.array([0.0]))
    v_d0 = graph.weights @ q0[0]
    error0 = fto_initial - v_d0
    bound = (
        graph.lambda_max
        * np.sqrt(graph.lambda_max / graph.lambda_min)
        * float(np.linalg.norm(error0, axis=0).max())
    )
    bound = max(bound, float(np.abs(graph.t1 @ fto_initial + graph.t2 @ q0[0]).max()))
    gain = oc.fto_exponent * oc.fto_k1 * graph.lambda_max * bound ** (oc.fto_exponent - 1.0)
    if gain * control_dt >= 1.0:
        problems.append(
            (
                "time.control_dt_s",
                (
                    "too coarse for the FTO: a k1 lambda_max "
                    f"|e|^(a-1) dt = {gain * control_dt:.3g} "
                    ">= 1 with the initial observer error |e| "
                    f"<= {bound:.3g} m/s; explicit Euler of "
                    "(24) would diverge (docs/design.md, erratum 10). "
                    "Use a smaller control_dt_s, a smaller "
                    "fto_k1, or start observers.fto_initial "
                    "closer to the leaders' velocity"
                ),
            )
        )
