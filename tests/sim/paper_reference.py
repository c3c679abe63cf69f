"""An independent NumPy implementation of the paper case, for speed and for agreement.

Written from the paper's equations and docs/design.md, not from safehull's control code:
per control period (1 kHz, zero-order hold) and follower i, with the broadcast of the
period (every follower reads one snapshot):

- FTO (23)-(24): e_i = sum_j a_ij (v_hat_i - v_hat_j) (v_hat_j = q_j for a leader),
  d v_hat_i/dt = -k1 sig^a(e_i) - k2 sgn(e_i), explicit Euler;
- nominal (35)-(41) with errata 1-2: z2 = sum_j a_ij (x_i - x_j), v* = -k3 z2 + v_hat_i,
  z3 = v_i - v*, dv*/dt = -k3 sum_j a_ij (v_i - v_j) + d v_hat_i/dt,
  u_bar = -g_bar - rho v - Delta_hat - z2 - k4 z3 + dv*/dt;
- ECBF rows (48)-(61) on a = u + g_bar (erratum 5) with the worst-case margin (58), for
  every other follower, and the QP (62) with the box |a| <= alpha solved by quadprog
  (Goldfarb-Idnani, a dual active-set method: exact to round-off);
- ESO (17) advanced over the period by its exact zero-order-hold map (erratum 13; the
  matrix exponential by SciPy), x_hat(0) = x(0), v_hat(0) = v(0), Delta_hat(0) = 0;
- the plant (2) by classical RK4, Delta_i(t) = c_i + sum_l A_il sin(W_il t + phi_il)
  evaluated directly (no phasors).

The leaders' p, q come from the scenario's maneuver (``safehull.leaders.evaluate_leaders``:
the environment, not the controller). Plain Python over the followers, NumPy for the
vectors: what a researcher's first implementation of the paper looks like.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np
import quadprog
from scipy.linalg import expm

from safehull.leaders import evaluate_leaders


class ReferenceRun(NamedTuple):
    t: np.ndarray  # (S,) sample times of ``x`` (every ``log_every`` steps), s
    x: np.ndarray  # (S, N, 3) positions at those samples, m
    u: np.ndarray  # (S, N, 3) commands held from those samples, m/s^2
    min_margin: float  # min over steps and pairs of ||Lambda^-1 x_ij|| - D_s, m
    modified: np.ndarray  # (S, N) bool: the QP changed the nominal command at those samples
    modified_periods: int  # follower-periods where it did, over the whole run
    wall_s: float  # time in the loop, s


def eso_zoh(omega: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(17) for one axis as xi' = A xi + B [x, w], xi = [x_hat, v_hat, Delta_hat]:
    its exact map over dt with [x, w] held, xi+ = Phi xi + Gamma [x, w]."""
    a = np.array([[-3 * omega, 1.0, 0.0], [-3 * omega**2, 0.0, 1.0], [-(omega**3), 0.0, 0.0]])
    b = np.array([[3 * omega, 0.0], [3 * omega**2, 1.0], [omega**3, 0.0]])
    block = np.zeros((5, 5))
    block[:3, :3], block[:3, 3:] = a * dt, b * dt
    e = expm(block)
    return e[:3, :3], e[:3, 3:]


def disturbance(model, t: float) -> np.ndarray:
    """Delta (N, 3) at t."""
    return model.constant + (model.amplitude * np.sin(model.frequency * t + model.phase)).sum(1)


def run_reference(scenario, horizon: float | None = None) -> ReferenceRun:
    """The paper case of ``scenario`` (point mass, RK4, control every plant step, the ECBF
    filter on all pairs, worst-case margin, acceleration input form, the paper's sgn)."""
    paper_like = (
        scenario.plant == "translational" and scenario.integrator == "rk4"
        and scenario.control_every == 1 and scenario.fto_mode == "sgn"
        and scenario.input_form == "acceleration" and scenario.safety_method == "ecbf"
        and scenario.controller.margin_mode == 0 and not scenario.fan.enabled
        and scenario.barriers.shape[0] == 0 and scenario.links.delay == 0.0
        and scenario.links.loss == 0.0 and scenario.links.position_noise == 0.0
        and scenario.links.velocity_noise == 0.0
    )  # fmt: skip
    if not paper_like:
        raise ValueError(
            "the reference covers the paper's cases: the translational plant by RK4, control "
            "every step, the sgn of (24), ECBF rows on a = u + g_bar with the worst-case "
            "margin, no walls, obstacles, fan or link effects"
        )
    dt, n = scenario.dt, scenario.n_followers
    steps = scenario.steps if horizon is None else int(round(horizon / dt))
    design = scenario.controller
    adjacency = scenario.graph.adjacency.toarray()
    a_ff, a_fl = adjacency[:n, :n], adjacency[:n, n:]
    k1, k2, power = design.fto_k1, design.fto_k2, design.fto_exponent
    k3, k4 = design.k3, design.k4
    gain_h, gain_hdot = scenario.ecbf_gains
    metric = np.asarray(scenario.metric)  # diag (Lambda^-1)^2
    safe, bound = scenario.safe_distance, scenario.disturbance_bound
    alpha = np.asarray(scenario.alpha, dtype=float)
    drag = np.asarray(scenario.drag, dtype=float)
    gravity = np.array([0.0, 0.0, -scenario.gravity])
    model = scenario.disturbance
    maps = [[eso_zoh(w, dt) for w in scenario.eso_bandwidth[i]] for i in range(n)]

    x = np.array(scenario.initial_position, dtype=float)
    v = np.array(scenario.initial_velocity, dtype=float)
    vhat = np.array(scenario.fto_initial, dtype=float)
    eso = np.stack([x, v, np.zeros_like(x)], axis=2)  # (N, axis, [x_hat, v_hat, Delta_hat])
    phi = np.array([[m[0] for m in row] for row in maps])  # (N, axis, 3, 3)
    gamma = np.array([[m[1] for m in row] for row in maps])  # (N, axis, 3, 2)
    # (23), (35) and its rate in the Laplacian's form: sum_j a_ij (s_i - s_j) = T1 s + T2 s_L
    t1 = np.diag(adjacency[:n].sum(1)) - a_ff
    t2 = -a_fl
    u = np.zeros((n, 3))
    times = np.arange(steps + 1) * dt
    p_all, q_all, _ = evaluate_leaders(scenario.maneuver, times)
    every = scenario.log_every
    samples = steps // every + 1
    log_t, log_x, log_u = np.zeros(samples), np.zeros((samples, n, 3)), np.zeros((samples, n, 3))
    log_modified = np.zeros((samples, n), dtype=bool)
    min_h, modified = np.inf, np.zeros(n, dtype=bool)
    modified_periods = 0
    pair_i, pair_j = np.triu_indices(n, 1)
    others = [np.array([j for j in range(n) if j != i]) for i in range(n)]
    box_c, box_b = np.hstack([np.eye(3), -np.eye(3)]), -np.repeat(alpha, 6).reshape(n, 6)
    share = alpha[:, None] / (alpha[:, None] + alpha[None, :])

    began = time.perf_counter()
    for k in range(steps + 1):
        t = k * dt
        d = x[pair_i] - x[pair_j]  # the barrier (48) of every pair at this step, as the margin
        min_h = min(min_h, float(np.sqrt((d * metric * d).sum(1)).min()) - safe)
        p, q = p_all[k], q_all[k]
        e = t1 @ vhat + t2 @ q
        rate = -k1 * np.abs(e) ** power * np.sign(e) - k2 * np.sign(e)
        z2 = t1 @ x + t2 @ p
        z3 = v - (-k3 * z2 + vhat)
        u_bar = -gravity - drag * v - eso[:, :, 2] - z2 - k4 * z3 - k3 * (t1 @ v + t2 @ q) + rate
        y0 = u_bar + gravity  # (61)-(62) on a = u + g_bar
        if not scenario.safety_enabled:
            u[:] = u_bar
        for i in range(n if scenario.safety_enabled else 0):
            j = others[i]
            xij, vij = x[i] - x[j], v[i] - v[j]  # (K, 3)
            a_rows = -2.0 * metric * xij
            h = (xij * metric * xij).sum(1) - safe**2
            hdot = 2.0 * (xij * metric * vij).sum(1)
            b0 = gain_h * h + gain_hdot * hdot + 2.0 * (vij * metric * vij).sum(1)
            b0 -= (a_rows * (drag[i] * v[i] - drag[j] * v[j])).sum(1)
            rhs = share[i, j] * (b0 - 2.0 * np.linalg.norm(a_rows, axis=1) * bound)
            c = np.hstack([-a_rows.T, box_c])
            y = quadprog.solve_qp(np.eye(3), y0[i], c, np.concatenate([-rhs, box_b[i]]), 0)[0]
            modified[i] = np.any(np.abs(y - y0[i]) > 1e-9 * (1.0 + np.abs(y0[i])))
            modified_periods += int(modified[i])
            u[i] = y - gravity
        w = u + gravity + drag * v
        eso = (np.einsum("naij,naj->nai", phi, eso)
               + np.einsum("naij,naj->nai", gamma, np.stack([x, w], axis=2)))  # fmt: skip
        vhat = vhat + dt * rate
        if k % every == 0:
            s = k // every
            log_t[s], log_x[s], log_u[s], log_modified[s] = t, x, u, modified
        if k == steps:
            break
        d0, d_mid, d1 = (disturbance(model, t + f * dt) for f in (0.0, 0.5, 1.0))
        base = u + gravity
        a1 = base + drag * v + d0
        v2 = v + 0.5 * dt * a1
        a2 = base + drag * v2 + d_mid
        v3 = v + 0.5 * dt * a2
        a3 = base + drag * v3 + d_mid
        v4 = v + dt * a3
        a4 = base + drag * v4 + d1
        x = x + dt / 6.0 * (v + 2.0 * v2 + 2.0 * v3 + v4)
        v = v + dt / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
    wall = time.perf_counter() - began
    return ReferenceRun(log_t, log_x, log_u, min_h, log_modified, modified_periods, wall)
