"""Lumped disturbance Delta_i(t) of the translational model (2).

Every model here is a constant plus a finite sum of sinusoids per follower and axis,

    Delta_i,k(t) = c_i,k + sum_l A_i,l,k sin(W_i,l,k t + phi_i,l,k),

which is exact at any t (the RK4 stages need mid-step values), smooth, and has the
bounds (16) in closed form: ||Delta_i|| <= || |c_i| + sum_l A_i,l || and
||dDelta_i/dt|| <= || sum_l A_i,l W_i,l ||. A seeded band-limited random process is
the spectral representation with random frequencies and phases.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numba as nb
import numpy as np


@dataclass(frozen=True)
class SinusoidSum:
    """Arrays of a sum-of-sinusoids disturbance.

    Attributes
    ----------
    constant : (N, 3) m/s^2
    amplitude : (N, L, 3) m/s^2
    frequency : (N, L, 3) rad/s
    phase : (N, L, 3) rad
    """

    constant: np.ndarray
    amplitude: np.ndarray
    frequency: np.ndarray
    phase: np.ndarray

    @property
    def n_followers(self) -> int:
        return self.constant.shape[0]

    def bound(self) -> float:
        """Delta_bar of (16): max over followers of || |c_i| + sum_l |A_i,l| ||, m/s^2."""
        per_axis = np.abs(self.constant) + np.abs(self.amplitude).sum(axis=1)
        return float(np.linalg.norm(per_axis, axis=1).max(initial=0.0))

    def rate_bound(self) -> float:
        """Delta-dot-bar of (16): max over followers of || sum_l |A_i,l W_i,l| ||, m/s^3."""
        per_axis = np.abs(self.amplitude * self.frequency).sum(axis=1)
        return float(np.linalg.norm(per_axis, axis=1).max(initial=0.0))

    def evaluate(self, t: np.ndarray) -> np.ndarray:
        """Delta at times ``t`` (T,), returned as (T, N, 3)."""
        t = np.asarray(t, dtype=float)
        out = np.broadcast_to(self.constant, (t.size, *self.constant.shape)).copy()
        for ell in range(self.amplitude.shape[1]):
            out += self.amplitude[None, :, ell] * np.sin(
                self.frequency[None, :, ell] * t[:, None, None] + self.phase[None, :, ell]
            )
        return out


def sinusoid_sum(
    n_followers: int,
    constant=(0.0, 0.0, 0.0),
    sinusoids=(),
    follower_phase_step=(0.0, 0.0, 0.0),
    follower_phase_offset=(0.0, 0.0, 0.0),
    random_rms=None,
    random_band=(0.1, 2.0),
    random_components: int = 16,
    rng: np.random.Generator | None = None,
) -> SinusoidSum:
    """Assemble a disturbance model.

    Parameters
    ----------
    n_followers : int
    constant : (3,) m/s^2, the same for every follower
    sinusoids : sequence of (amplitude (3,), frequency (3,), phase_multiplier)
        Component l of follower i gets phase ``phase_multiplier * phi_i`` with
        ``phi_i = (i - 1) * follower_phase_step + follower_phase_offset`` (1-based i),
        which is docs/design.md's paper disturbance for multipliers 1 and 2.
    random_rms : (3,) m/s^2 or None
        If given, add a band-limited random process per follower and axis with this RMS:
        ``random_components`` sinusoids of equal amplitude ``rms sqrt(2/K)`` at
        frequencies uniform in ``random_band`` (rad/s) and uniform phases, drawn from ``rng``.
    rng : numpy.random.Generator
        Required with ``random_rms``.
    """
    n = n_followers
    index = np.arange(n, dtype=float)[:, None]
    phi = index * np.asarray(follower_phase_step, float) + np.asarray(follower_phase_offset, float)
    amps, freqs, phases = [], [], []
    for amplitude, frequency, multiplier in sinusoids:
        amps.append(np.broadcast_to(np.asarray(amplitude, float), (n, 3)))
        freqs.append(np.broadcast_to(np.asarray(frequency, float), (n, 3)))
        phases.append(multiplier * phi)
    if random_rms is not None:
        if rng is None:
            raise ValueError("a random disturbance needs a seeded numpy Generator")
        k = int(random_components)
        lo, hi = random_band
        rms = np.asarray(random_rms, float)
        draws_w = rng.uniform(lo, hi, size=(n, k, 3))
        draws_phi = rng.uniform(0.0, 2.0 * np.pi, size=(n, k, 3))
        for ell in range(k):
            amps.append(np.broadcast_to(rms * np.sqrt(2.0 / k), (n, 3)))
            freqs.append(draws_w[:, ell])
            phases.append(draws_phi[:, ell])

    def stacked(parts):  # (N, L, 3); L = 0 without sinusoids: the loop then does no work
        return np.ascontiguousarray(np.stack(parts, axis=1)) if parts else np.zeros((n, 0, 3))

    return SinusoidSum(
        constant=np.broadcast_to(np.asarray(constant, float), (n, 3)).copy(),
        amplitude=stacked(amps),
        frequency=stacked(freqs),
        phase=stacked(phases),
    )


class Oscillator(NamedTuple):
    """Phasors of a :class:`SinusoidSum` for stepping on a fixed half-step grid.

    ``sin`` and ``cos`` (N, L, 3) hold sin and cos of W t + phi at the current time;
    ``rot_sin`` and ``rot_cos`` the sine and cosine of W h for the half step h. Advancing
    is a rotation (4 multiplications) instead of a sine evaluation; the drift is a few
    ulps per step and is removed by :func:`oscillator_reset` every
    ``engine.RESYNC_STEPS`` plant steps. ``at_step`` (1,) int64: the plant step whose start
    time the phasors hold (-1 before the first reset), so that a chunk of the loop that
    resumes where the last one stopped goes on without re-anchoring.
    """

    sin: np.ndarray
    cos: np.ndarray
    rot_sin: np.ndarray
    rot_cos: np.ndarray
    at_step: np.ndarray


def make_oscillator(model: SinusoidSum, half_step: float) -> Oscillator:
    shape = model.amplitude.shape
    return Oscillator(
        np.zeros(shape),
        np.zeros(shape),
        np.sin(model.frequency * half_step),
        np.cos(model.frequency * half_step),
        np.full(1, -1, dtype=np.int64),
    )


@nb.njit(cache=True, inline="always")
def oscillator_reset(frequency, phase, osc, t):
    """Set the phasors exactly to time t."""
    n, count = frequency.shape[0], frequency.shape[1]
    for i in range(n):
        for ell in range(count):
            for k in range(3):
                arg = frequency[i, ell, k] * t + phase[i, ell, k]
                osc.sin[i, ell, k] = np.sin(arg)
                osc.cos[i, ell, k] = np.cos(arg)


@nb.njit(cache=True, inline="always")
def oscillator_advance(constant, amplitude, osc, out):
    """Advance the phasors by one half step and write Delta (N, 3) at the new time."""
    oscillator_advance_rows(constant, amplitude, osc, out, 0, amplitude.shape[0])


@nb.njit(cache=True, inline="always")
def oscillator_advance_rows(constant, amplitude, osc, out, first, last):
    """:func:`oscillator_advance` for followers first <= i < last (a thread's block: each
    follower's phasors are its own)."""
    count = amplitude.shape[1]
    for i in range(first, last):
        for k in range(3):
            acc = constant[i, k]
            for ell in range(count):
                s, c = osc.sin[i, ell, k], osc.cos[i, ell, k]
                rs, rc = osc.rot_sin[i, ell, k], osc.rot_cos[i, ell, k]
                s_new = s * rc + c * rs
                c_new = c * rc - s * rs
                osc.sin[i, ell, k] = s_new
                osc.cos[i, ell, k] = c_new
                acc += amplitude[i, ell, k] * s_new
            out[i, k] = acc


class Fan(NamedTuple):
    """A localized, gusty horizontal jet (the experiment's room fan, Sec. 5).

    At a point x, with d = x - position, s = d . direction along the jet and r its distance
    from the jet's axis:

        Delta_fan(x, t) = strength * exp(-r^2 / (2 radius^2)) * (1 + tanh(s / onset)) / 2
                          * (1 + sum_k a_k sin(w_k t + phi_k)) * direction.

    Attributes
    ----------
    enabled : bool
    position : (3,) m; direction : (3,) unit vector; strength : m/s^2 on the axis
    radius : m, width of the jet; onset : m, length over which it builds up at the fan
    gust_amplitude, gust_frequency, gust_phase : (K,) relative amplitudes, rad/s, rad
    """

    enabled: bool
    position: np.ndarray
    direction: np.ndarray
    strength: float
    radius: float
    onset: float
    gust_amplitude: np.ndarray
    gust_frequency: np.ndarray
    gust_phase: np.ndarray


def no_fan() -> Fan:
    z = np.zeros(1)
    return Fan(False, np.zeros(3), np.array([1.0, 0.0, 0.0]), 0.0, 1.0, 1.0, z, z, z)


def fan_bounds(fan: Fan, speed_bound: float) -> tuple[float, float]:
    """Bounds (16) of the fan's field: ||Delta_fan|| and ||d/dt Delta_fan|| along a path
    at speed at most ``speed_bound`` (m/s), from the field's largest gradient
    1/(radius sqrt e) + 1/(2 onset)."""
    if not fan.enabled:
        return 0.0, 0.0
    gust = 1.0 + float(np.abs(fan.gust_amplitude).sum())
    gradient = 1.0 / (fan.radius * np.sqrt(np.e)) + 1.0 / (2.0 * fan.onset)
    rate = fan.strength * (
        gust * gradient * speed_bound + float(np.abs(fan.gust_amplitude * fan.gust_frequency).sum())
    )
    return fan.strength * gust, rate


@nb.njit(cache=True, inline="always")
def fan_profile(fan, x):
    """The jet's spatial profile at x, in [0, 1]."""
    s = 0.0
    dd = 0.0
    for k in range(3):
        d = x[k] - fan.position[k]
        s += d * fan.direction[k]
        dd += d * d
    r2 = max(0.0, dd - s * s)
    return np.exp(-r2 / (2.0 * fan.radius * fan.radius)) * 0.5 * (1.0 + np.tanh(s / fan.onset))


@nb.njit(cache=True, inline="always")
def fan_gust(fan, t):
    """The gust factor 1 + sum_k a_k sin(w_k t + phi_k)."""
    g = 1.0
    for k in range(fan.gust_amplitude.shape[0]):
        g += fan.gust_amplitude[k] * np.sin(fan.gust_frequency[k] * t + fan.gust_phase[k])
    return g


@nb.njit(cache=True, forceinline=False)
def add_fan_series(fan, t, x, out):
    """out[s, i] += Delta_fan(x[s, i], t[s]) for samples (T,) and positions (T, N, 3)."""
    if not fan.enabled:
        return
    for s in range(t.shape[0]):
        gust = fan_gust(fan, t[s])
        for i in range(x.shape[1]):
            w = fan.strength * fan_profile(fan, x[s, i]) * gust
            for k in range(3):
                out[s, i, k] += w * fan.direction[k]


def total_disturbance(model: SinusoidSum, fan: Fan, t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Delta_i at times t (T,) for positions x (T, N, 3): the time model plus the fan."""
    out = model.evaluate(t)
    add_fan_series(fan, np.ascontiguousarray(t, dtype=float), np.ascontiguousarray(x), out)
    return out
