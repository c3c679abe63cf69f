"""ESO (17)-(20) and FTO (23)-(24) as blocks, against their theorems and an independent
integration."""

import numpy as np
import pytest

from safehull.control.eso import (
    eso_discretization,
    eso_discretize,
    eso_error_bound,
    eso_matrices,
    eso_settling_time,
    eso_update,
)
from safehull.control.fto import BOUNDARY_LAYER, IMPLICIT, SGN, fto_rate, synchronization_error
from safehull.graph.containment import containment_graph, fixed_time_bound

PAPER_EDGES = [[4, 1], [5, 2], [6, 3], [1, 2], [2, 3]]


@pytest.mark.parametrize(
    "omega, dt",
    [(w, dt) for w in (0.3, 5.0, 20.0, 80.0) for dt in (1e-4, 3e-3, 0.05, 0.3) if w * dt <= 6],
)
def test_compiled_eso_discretization_matches_60_digit_expm(omega, dt):
    """The closed form for any tick (e^(F T) = e^(-w T) (I + N T + N^2 T^2 / 2), N
    nilpotent) against mpmath's expm of the augmented matrix at 60 digits, for w T up to
    6 (30 times the largest a design accepts)."""
    mpmath = pytest.importorskip("mpmath")
    mpmath.mp.dps = 60
    F, G = eso_matrices(omega)
    block = mpmath.zeros(5, 5)
    for r in range(3):
        for c in range(3):
            block[r, c] = mpmath.mpf(F[r, c]) * mpmath.mpf(dt)
        for c in range(2):
            block[r, 3 + c] = mpmath.mpf(G[r, c]) * mpmath.mpf(dt)
    exact = mpmath.expm(block)
    phi_ref = np.array([[float(exact[r, c]) for c in range(3)] for r in range(3)])
    gamma_ref = np.array([[float(exact[r, 3 + c]) for c in range(2)] for r in range(3)])
    phi, gamma = np.zeros((3, 3, 3)), np.zeros((3, 3, 2))
    eso_discretize(np.full(3, omega), dt, phi, gamma)
    for k in range(3):
        # normwise per row: entries of e^(-w T) size next to O(1) ones
        for got, ref in ((phi[k], phi_ref), (gamma[k], gamma_ref)):
            scale = np.abs(ref).max(axis=1, keepdims=True)
            assert np.all(np.abs(got - ref) <= 1e-13 * scale)


def test_eso_discretization_matches_fine_rk4():
    omega, dt = 17.0, 2e-3
    phi, gamma = eso_discretization(np.full((1, 3), omega), dt)
    F, G = eso_matrices(omega)
    state = np.array([0.3, -1.2, 0.5])
    inputs = np.array([1.7, -0.4])  # x and w held over the period
    f = lambda s: F @ s + G @ inputs  # noqa: E731
    s, h = state.copy(), dt / 2000
    for _ in range(2000):
        k1 = f(s)
        k2 = f(s + h / 2 * k1)
        k3 = f(s + h / 2 * k2)
        k4 = f(s + h * k3)
        s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(phi[0, 0] @ state + gamma[0, 0] @ inputs, s, rtol=1e-10)


def test_eso_error_below_zeta1_after_t1():
    """Drive the plant (2) with a disturbance and an arbitrary input; the ESO error must
    stay below zeta_1 = 3 Delta-dot-bar / omega after T_1 (20)."""
    omega, dt = 20.0, 1e-3
    phi, gamma = eso_discretization(np.full((1, 3), omega), dt)
    amp = np.array([0.4, 0.2, 0.3])
    freq = np.array([1.1, 2.3, 0.6])
    rate_bound = float(np.linalg.norm(amp * freq))
    zeta1, t1 = eso_error_bound(rate_bound, omega), eso_settling_time(omega)
    gravity = np.array([0.0, 0.0, -9.8])
    drag = np.array([-0.1, -0.1, -0.05])
    x, v = np.zeros(3), np.zeros(3)
    state = np.zeros((3, 3))
    worst = 0.0
    for k in range(int(12 / dt)):
        t = k * dt
        u = -gravity + np.array([np.sin(0.7 * t), np.cos(1.3 * t), 0.2 * np.sin(3 * t)])
        delta = amp * np.sin(freq * t) + np.array([0.1, 0.0, -0.15])
        if t >= t1:
            worst = max(worst, float(np.linalg.norm(state[:, 2] - delta)))
        w = u + gravity + drag * v
        eso_update(state, phi[0], gamma[0], x, w)

        # exact-enough plant: RK4 with the disturbance at the stages
        def acc(tt, vv, u=u):
            return u + gravity + drag * vv + amp * np.sin(freq * tt) + np.array([0.1, 0.0, -0.15])

        a1 = acc(t, v)
        a2 = acc(t + dt / 2, v + dt / 2 * a1)
        a3 = acc(t + dt / 2, v + dt / 2 * a2)
        a4 = acc(t + dt, v + dt * a3)
        x = x + dt / 6 * (v + 2 * (v + dt / 2 * a1) + 2 * (v + dt / 2 * a2) + (v + dt * a3))
        v = v + dt / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
    assert worst <= zeta1
    assert worst > 0.2 * zeta1  # the bound is not vacuous for this input


def _run_fto(graph, q_fn, vhat0, mode, k1, k2, a, dt, horizon, return_travel=False):
    n = graph.n_followers
    vhat = vhat0.copy()
    e, rate = np.zeros(3), np.zeros(3)
    ff = np.ascontiguousarray(graph.follower_adjacency)
    fl = np.ascontiguousarray(graph.leader_adjacency)
    degree = graph.adjacency[:n].sum(axis=1)
    steps = int(round(horizon / dt))
    err = np.zeros(steps)
    travel = 0.0  # total variation of the estimates after half the horizon
    for k in range(steps):
        t = k * dt
        q = q_fn(t)
        err[k] = np.linalg.norm(vhat - graph.weights @ q, axis=1).max()
        bus = vhat.copy()
        for i in range(n):
            nb, ld = np.nonzero(ff[i])[0], np.nonzero(fl[i])[0]
            synchronization_error(bus[i], bus[nb], ff[i, nb], len(nb), q[ld], fl[i, ld], len(ld), e)
            fto_rate(e, degree[i], k1, k2, a, mode, 0.05, dt, rate)
            vhat[i] += dt * rate
            if k > steps // 2:
                travel += dt * np.abs(rate).sum()
    if return_travel:
        return travel
    return np.arange(steps) * dt, err


@pytest.mark.parametrize("mode, tol", [(SGN, 0.05), (BOUNDARY_LAYER, 0.05), (IMPLICIT, 0.01)])
def test_fto_settles_within_fixed_time_bound(mode, tol):
    """Theorem 3.2: with k2 > r_bar the estimation error vanishes before T2 (34), from any
    initial error, while the leaders accelerate (unknown to the followers)."""
    rng = np.random.default_rng(7 + mode)
    graph = containment_graph(3, 3, PAPER_EDGES)
    k1, k2, a, r_bar, dt = 1.0, 4.0, 2.0, 3.5, 1e-3
    bound = fixed_time_bound(graph.t1, k1, k2, a, r_bar)
    amp = rng.uniform(0.5, 2.0, (3, 3))
    freq = r_bar / amp * rng.uniform(0.3, 1.0, (3, 3))  # |r| = amp * freq <= r_bar
    phase = rng.uniform(0, 2 * np.pi, (3, 3))
    for trial in range(3):
        vhat0 = rng.uniform(-8, 8, (3, 3))
        t, err = _run_fto(
            graph, lambda t: amp * np.sin(freq * t + phase), vhat0, mode, k1, k2, a, dt, bound + 3.0
        )
        assert err[0] > 1.0
        assert np.all(err[t >= bound] <= tol), (trial, err[t >= bound].max())


def test_fto_needs_k2_above_r_bar():
    """With k2 < r_bar the leaders outrun the observer (the theorem's condition matters)."""
    graph = containment_graph(3, 3, PAPER_EDGES)
    freq = 2.0
    amp = 3.0 / freq  # r = 3 m/s^2 > k2 = 1
    t, err = _run_fto(
        graph,
        lambda t: np.full((3, 3), amp * np.sin(freq * t)),
        np.zeros((3, 3)),
        IMPLICIT,
        0.2,
        1.0,
        2.0,
        1e-3,
        20.0,
    )
    assert err[t > 10].max() > 0.05


def test_implicit_fto_does_not_chatter():
    """Erratum 9: the sgn of (24) makes d v_hat/dt a +-k2 square wave in discrete time;
    the implicit discretization tracks with the leaders' own variation instead."""
    graph = containment_graph(3, 3, PAPER_EDGES)
    q_fn = lambda t: np.full((3, 3), np.sin(0.8 * t))  # noqa: E731
    travel = {
        mode: _run_fto(
            graph, q_fn, np.zeros((3, 3)), mode, 1.0, 4.0, 2.0, 1e-3, 20.0, return_travel=True
        )
        for mode in (SGN, IMPLICIT)
    }
    leaders_travel = 9 * 10.0 * 0.8 * 2 / np.pi  # sum over 9 entries of int |d/dt sin|
    assert travel[IMPLICIT] < 1.5 * leaders_travel
    assert travel[SGN] > 5 * travel[IMPLICIT]
