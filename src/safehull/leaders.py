"""Virtual leaders (5): a maneuver script with exact position, velocity and acceleration.

A maneuver is a formation center plus one offset per leader (the "shape"). Both are
changed by primitives over time windows, each blended with the quintic smoothstep
``s(tau) = tau^3 (10 - 15 tau + 6 tau^2)`` so that p, q and r = q' are exact, continuous
and bounded (the paper only needs ||r_j||_inf <= r_bar, unknown to the followers).

Primitives add up: several may act at once (a climb during a morph, a weave during a
ramp). Velocity ramps and morphs each go from the previous target to their own, so those
of one kind must not overlap each other.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np


def smoothstep(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Quintic smoothstep on [0, 1] and its integral and first two derivatives.

    Parameters
    ----------
    tau : ndarray
        Normalized time; values outside [0, 1] are clipped.

    Returns
    -------
    integral, value, first, second : ndarray
        ``int_0^tau s``, ``s``, ``ds/dtau`` and ``d2s/dtau2``.
    """
    x = np.clip(tau, 0.0, 1.0)
    inside = (tau > 0.0) & (tau < 1.0)
    value = x**3 * (10.0 - 15.0 * x + 6.0 * x**2)
    integral = x**4 * (2.5 - 3.0 * x + x**2) + np.where(tau > 1.0, tau - 1.0, 0.0)
    first = np.where(inside, 30.0 * x**2 * (1.0 - x) ** 2, 0.0)
    second = np.where(inside, 60.0 * x * (1.0 - x) * (1.0 - 2.0 * x), 0.0)
    return integral, value, first, second


@dataclass(frozen=True)
class Move:
    """Displace the formation center by ``delta`` (m) over [start, end] s."""

    start: float
    end: float
    delta: tuple[float, float, float]


@dataclass(frozen=True)
class VelocityRamp:
    """Change the center's cruise velocity to ``velocity`` (m/s) over [start, end] s."""

    start: float
    end: float
    velocity: tuple[float, float, float]


@dataclass(frozen=True)
class Weave:
    """Add ``w(t) * amplitude * sin(frequency (t - start) + phase)`` to the center.

    ``w`` rises from 0 to 1 over the first ``rise`` seconds of [start, end] and falls
    back over the last ``fall`` seconds. Amplitude in m, frequency in rad/s.
    """

    start: float
    end: float
    amplitude: tuple[float, float, float]
    frequency: float
    phase: float = 0.0
    rise: float = 1.0
    fall: float = 1.0


@dataclass(frozen=True)
class Morph:
    """Blend the leader offsets from the previous shape to ``shape`` (M x 3, m)."""

    start: float
    end: float
    shape: tuple[tuple[float, float, float], ...]


Primitive = Move | VelocityRamp | Weave | Morph


@dataclass(frozen=True)
class LeaderManeuver:
    """Center, initial shape and a list of primitives.

    Attributes
    ----------
    center : (3,) initial formation center, m
    shape : (M, 3) initial leader offsets from the center, m
    primitives : sequence of Move | VelocityRamp | Weave | Morph
    """

    center: tuple[float, float, float]
    shape: tuple[tuple[float, float, float], ...]
    primitives: tuple[Primitive, ...] = field(default_factory=tuple)

    @property
    def n_leaders(self) -> int:
        return len(self.shape)


def maneuver_conflicts(maneuver: LeaderManeuver) -> list[str]:
    """Problems with the primitive list: empty windows, overlaps, wrong shape sizes."""
    problems = []
    for k, prim in enumerate(maneuver.primitives):
        if not prim.end > prim.start:
            problems.append(f"maneuver[{k}]: end ({prim.end}) must be after start ({prim.start})")
        if isinstance(prim, Morph) and len(prim.shape) != maneuver.n_leaders:
            problems.append(
                f"maneuver[{k}]: shape has {len(prim.shape)} offsets, "
                f"the team has {maneuver.n_leaders} leaders"
            )
        if isinstance(prim, Weave) and prim.rise + prim.fall > prim.end - prim.start + 1e-12:
            problems.append(f"maneuver[{k}]: rise + fall exceed the window")
    for kind in (VelocityRamp, Morph):
        windows = sorted(
            (p.start, p.end, k) for k, p in enumerate(maneuver.primitives) if isinstance(p, kind)
        )
        for (s0, e0, k0), (s1, _, k1) in zip(windows, windows[1:], strict=False):
            if s1 < e0:
                problems.append(
                    f"maneuver[{k1}]: {kind.__name__} overlaps maneuver[{k0}] "
                    f"({s1} < {e0}); each goes from the previous target to its own"
                )
    return problems


def _window(t: np.ndarray, start: float, end: float):
    length = end - start
    integral, value, first, second = smoothstep((t - start) / length)
    return length, integral, value, first, second


def _weave_envelope(t: np.ndarray, prim: Weave):
    _, _, up, up1, up2 = _window(t, prim.start, prim.start + prim.rise)
    _, _, down, down1, down2 = _window(t, prim.end - prim.fall, prim.end)
    w = up - down
    w1 = up1 / prim.rise - down1 / prim.fall
    w2 = up2 / prim.rise**2 - down2 / prim.fall**2
    return w, w1, w2


def evaluate_leaders(
    maneuver: LeaderManeuver, t: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Leader positions, velocities and accelerations (5) at times ``t``.

    Parameters
    ----------
    maneuver : LeaderManeuver
    t : (T,) ndarray, s

    Returns
    -------
    p, q, r : (T, M, 3) ndarray
        Position (m), velocity (m/s) and acceleration (m/s^2) of each leader.
    """
    t = np.asarray(t, dtype=float)
    center = np.broadcast_to(np.asarray(maneuver.center, float), (t.size, 3)).copy()
    center_v = np.zeros((t.size, 3))
    center_a = np.zeros((t.size, 3))
    offset = np.broadcast_to(np.asarray(maneuver.shape, float), (t.size, maneuver.n_leaders, 3))
    offset = offset.copy()
    offset_v = np.zeros_like(offset)
    offset_a = np.zeros_like(offset)

    cruise = np.zeros(3)
    shape = np.asarray(maneuver.shape, float)
    for prim in sorted(maneuver.primitives, key=lambda p: p.start):
        length, integral, value, first, second = _window(t, prim.start, prim.end)
        if isinstance(prim, Move):
            delta = np.asarray(prim.delta, float)
            center += value[:, None] * delta
            center_v += (first / length)[:, None] * delta
            center_a += (second / length**2)[:, None] * delta
        elif isinstance(prim, VelocityRamp):
            target = np.asarray(prim.velocity, float)
            dv = target - cruise
            cruise = target
            center += (length * integral)[:, None] * dv
            center_v += value[:, None] * dv
            center_a += (first / length)[:, None] * dv
        elif isinstance(prim, Weave):
            amp = np.asarray(prim.amplitude, float)
            w, w1, w2 = _weave_envelope(t, prim)
            arg = prim.frequency * (t - prim.start) + prim.phase
            g, g1 = np.sin(arg), prim.frequency * np.cos(arg)
            g2 = -(prim.frequency**2) * g
            center += (w * g)[:, None] * amp
            center_v += (w1 * g + w * g1)[:, None] * amp
            center_a += (w2 * g + 2.0 * w1 * g1 + w * g2)[:, None] * amp
        elif isinstance(prim, Morph):
            target = np.asarray(prim.shape, float)
            dshape = target - shape
            shape = target
            offset += value[:, None, None] * dshape
            offset_v += (first / length)[:, None, None] * dshape
            offset_a += (second / length**2)[:, None, None] * dshape
        else:  # pragma: no cover - the union above is closed
            raise TypeError(f"unknown primitive {prim!r}")
    p = center[:, None, :] + offset
    q = center_v[:, None, :] + offset_v
    r = center_a[:, None, :] + offset_a
    return p, q, r


def max_leader_acceleration(
    maneuver: LeaderManeuver, horizon_s: float, grid_dt_s: float = 1e-3
) -> tuple[float, float, int]:
    """Largest ``||r_j(t)||_inf`` over a fine grid on [0, horizon].

    Returns
    -------
    value : float, m/s^2
    time : float, s, where it occurs
    leader : int, 0-based leader index
    """
    n = int(np.ceil(horizon_s / grid_dt_s)) + 1
    t = np.linspace(0.0, horizon_s, n)
    best, best_t, best_j = 0.0, 0.0, 0
    for chunk in np.array_split(np.arange(n), max(1, n // 20000)):
        _, _, r = evaluate_leaders(maneuver, t[chunk])
        norm = np.abs(r).max(axis=2)
        k, j = np.unravel_index(np.argmax(norm), norm.shape)
        if norm[k, j] > best:
            best, best_t, best_j = float(norm[k, j]), float(t[chunk][k]), int(j)
    return best, best_t, best_j


def as_primitives(items: Sequence[Primitive]) -> tuple[Primitive, ...]:
    """Primitives in start order (the order in which targets chain)."""
    return tuple(sorted(items, key=lambda p: p.start))
