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
from typing import NamedTuple

import numba as nb
import numpy as np

from safehull.geometry import cross3, rotation_about


@nb.njit(cache=True, inline="always")
def smoothstep(tau):
    """Quintic smoothstep s(tau) = tau^3 (10 - 15 tau + 6 tau^2) on [0, 1], clipped outside.

    Returns
    -------
    integral, value, first, second : float
        ``int_0^tau s`` (continued linearly past 1), ``s``, ``ds/dtau``, ``d2s/dtau2``.
    """
    if tau <= 0.0:
        return 0.0, 0.0, 0.0, 0.0
    if tau >= 1.0:
        return tau - 0.5, 1.0, 0.0, 0.0
    x = tau
    integral = x**4 * (2.5 - 3.0 * x + x * x)
    value = x**3 * (10.0 - 15.0 * x + 6.0 * x * x)
    first = 30.0 * x * x * (1.0 - x) ** 2
    second = 60.0 * x * (1.0 - x) * (1.0 - 2.0 * x)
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


@dataclass(frozen=True)
class Rotate:
    """Rotate the leader offsets rigidly by ``angle`` (rad) about ``axis`` (through the
    formation center) over [start, end]: the formation turns and its hull keeps its size
    (a morph to a rotated shape would shrink it mid-turn)."""

    start: float
    end: float
    angle: float
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)


Primitive = Move | VelocityRamp | Weave | Morph | Rotate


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
        if isinstance(prim, Rotate) and not np.linalg.norm(prim.axis) > 0.0:
            problems.append(f"maneuver[{k}]: the rotation axis must not be zero")
    # Ramps chain velocities, morphs and rotations chain the shape: none may overlap its kind.
    for kinds in ((VelocityRamp,), (Morph, Rotate)):
        windows = sorted(
            (p.start, p.end, k) for k, p in enumerate(maneuver.primitives) if isinstance(p, kinds)
        )
        for (_, e0, k0), (s1, _, k1) in zip(windows, windows[1:], strict=False):
            if s1 < e0:
                problems.append(
                    f"maneuver[{k1}]: {type(maneuver.primitives[k1]).__name__} overlaps "
                    f"maneuver[{k0}] ({s1} < {e0}); each goes from the previous shape or "
                    "velocity to its own"
                )
    return problems


MOVE, VELOCITY_RAMP, WEAVE, MORPH, ROTATE = 0, 1, 2, 3, 4


class LeaderTable(NamedTuple):
    """A maneuver as arrays for compiled evaluation (P primitives, M leaders).

    kinds (P,) int64; window (P, 4) start, end, rise, fall (s); vec (P, 3) the move's
    delta, the ramp's velocity change, the weave's amplitude or the rotation's unit axis;
    wave (P, 2) weave frequency (rad/s) and phase, or the rotation's angle (rad); dshape
    (P, M, 3) the morph's offset change;
    center (3,) and shape (M, 3) at t = 0.
    """

    kinds: np.ndarray
    window: np.ndarray
    vec: np.ndarray
    wave: np.ndarray
    dshape: np.ndarray
    center: np.ndarray
    shape: np.ndarray


def leader_table(maneuver: LeaderManeuver) -> LeaderTable:
    """Compile a maneuver into a :class:`LeaderTable` (targets chained in start order)."""
    prims = as_primitives(maneuver.primitives)
    m = maneuver.n_leaders
    count = len(prims)
    kinds = np.zeros(count, dtype=np.int64)
    window = np.zeros((count, 4))
    vec = np.zeros((count, 3))
    wave = np.zeros((count, 2))
    dshape = np.zeros((count, m, 3))
    cruise = np.zeros(3)
    shape = np.asarray(maneuver.shape, float)
    for k, prim in enumerate(prims):
        window[k, :2] = prim.start, prim.end
        if isinstance(prim, Move):
            kinds[k] = MOVE
            vec[k] = prim.delta
        elif isinstance(prim, VelocityRamp):
            kinds[k] = VELOCITY_RAMP
            target = np.asarray(prim.velocity, float)
            vec[k] = target - cruise
            cruise = target
        elif isinstance(prim, Weave):
            kinds[k] = WEAVE
            window[k, 2:] = prim.rise, prim.fall
            vec[k] = prim.amplitude
            wave[k] = prim.frequency, prim.phase
        elif isinstance(prim, Morph):
            kinds[k] = MORPH
            target = np.asarray(prim.shape, float)
            dshape[k] = target - shape
            shape = target
        elif isinstance(prim, Rotate):
            kinds[k] = ROTATE
            axis = np.asarray(prim.axis, float)
            vec[k] = axis / np.linalg.norm(axis)
            wave[k, 0] = prim.angle
            shape = shape @ rotation_about(vec[k], prim.angle).T
        else:  # pragma: no cover - the union is closed
            raise TypeError(f"unknown primitive {prim!r}")
    initial_shape = np.array(maneuver.shape, dtype=float).reshape(m, 3)
    return LeaderTable(
        kinds, window, vec, wave, dshape, np.asarray(maneuver.center, float).copy(), initial_shape
    )


@nb.njit(cache=True, inline="always")
def rotate_offsets(axis, theta, rate, accel, p, q, r):
    """Offsets o, o', o'' (rows of p, q, r) -> those of R(theta(t)) o about the unit axis.

    With w = theta' axis: (R o)' = R o' + w x R o and
    (R o)'' = R o'' + 2 w x R o' + theta'' axis x R o + w x (w x R o).
    """
    a0, a1, a2 = axis[0], axis[1], axis[2]
    sn, cs = np.sin(theta), np.cos(theta)
    for j in range(p.shape[0]):
        rows = (p, q, r)
        for which in range(3):
            arr = rows[which]
            x0, x1, x2 = arr[j, 0], arr[j, 1], arr[j, 2]
            c0, c1, c2 = cross3(a0, a1, a2, x0, x1, x2)
            dot = (1.0 - cs) * (a0 * x0 + a1 * x1 + a2 * x2)
            arr[j, 0] = cs * x0 + sn * c0 + dot * a0
            arr[j, 1] = cs * x1 + sn * c1 + dot * a1
            arr[j, 2] = cs * x2 + sn * c2 + dot * a2
        # p, q, r now hold R o, R o', R o''.
        po0, po1, po2 = p[j, 0], p[j, 1], p[j, 2]
        k0, k1, k2 = cross3(a0, a1, a2, po0, po1, po2)  # axis x R o
        kk0, kk1, kk2 = cross3(a0, a1, a2, k0, k1, k2)  # axis x (axis x R o)
        m0, m1, m2 = cross3(a0, a1, a2, q[j, 0], q[j, 1], q[j, 2])  # axis x R o'
        r[j, 0] += 2.0 * rate * m0 + accel * k0 + rate * rate * kk0
        r[j, 1] += 2.0 * rate * m1 + accel * k1 + rate * rate * kk1
        r[j, 2] += 2.0 * rate * m2 + accel * k2 + rate * rate * kk2
        q[j, 0] += rate * k0
        q[j, 1] += rate * k1
        q[j, 2] += rate * k2


@nb.njit(cache=True, inline="always")
def leaders_at(table, t, p, q, r):
    """Leader positions, velocities and accelerations (5) at time t, written in place.

    Parameters
    ----------
    table : LeaderTable
    t : float, s
    p, q, r : (M, 3) outputs, m, m/s, m/s^2
    """
    m = table.shape.shape[0]
    cp0, cp1, cp2 = table.center[0], table.center[1], table.center[2]
    cv0 = cv1 = cv2 = 0.0
    ca0 = ca1 = ca2 = 0.0
    for j in range(m):
        for d in range(3):
            p[j, d] = table.shape[j, d]
            q[j, d] = 0.0
            r[j, d] = 0.0
    for k in range(table.kinds.shape[0]):
        start, end = table.window[k, 0], table.window[k, 1]
        if t <= start:
            continue
        kind = table.kinds[k]
        length = end - start
        integral, value, first, second = smoothstep((t - start) / length)
        if kind == MORPH:
            for j in range(m):
                for d in range(3):
                    ds = table.dshape[k, j, d]
                    p[j, d] += value * ds
                    q[j, d] += first / length * ds
                    r[j, d] += second / length**2 * ds
            continue
        if kind == ROTATE:
            angle = table.wave[k, 0]
            rotate_offsets(
                table.vec[k], angle * value, angle * first / length,
                angle * second / length**2, p, q, r,
            )  # fmt: skip
            continue
        if kind == MOVE:
            cx, cv, ca = value, first / length, second / length**2
        elif kind == VELOCITY_RAMP:
            cx, cv, ca = length * integral, value, first / length
        else:  # WEAVE: w(t) sin(f (t - start) + phase), w up over rise, down over fall
            if t >= end:
                continue
            rise, fall = table.window[k, 2], table.window[k, 3]
            _, up, up1, up2 = smoothstep((t - start) / rise)
            _, down, down1, down2 = smoothstep((t - (end - fall)) / fall)
            w = up - down
            w1 = up1 / rise - down1 / fall
            w2 = up2 / rise**2 - down2 / fall**2
            freq = table.wave[k, 0]
            arg = freq * (t - start) + table.wave[k, 1]
            sn, cs = np.sin(arg), np.cos(arg)
            cx = w * sn
            cv = w1 * sn + w * freq * cs
            ca = w2 * sn + 2.0 * w1 * freq * cs - w * freq * freq * sn
        cp0 += cx * table.vec[k, 0]
        cp1 += cx * table.vec[k, 1]
        cp2 += cx * table.vec[k, 2]
        cv0 += cv * table.vec[k, 0]
        cv1 += cv * table.vec[k, 1]
        cv2 += cv * table.vec[k, 2]
        ca0 += ca * table.vec[k, 0]
        ca1 += ca * table.vec[k, 1]
        ca2 += ca * table.vec[k, 2]
    for j in range(m):
        p[j, 0] += cp0
        p[j, 1] += cp1
        p[j, 2] += cp2
        q[j, 0] += cv0
        q[j, 1] += cv1
        q[j, 2] += cv2
        r[j, 0] += ca0
        r[j, 1] += ca1
        r[j, 2] += ca2


@nb.njit(cache=True, forceinline=False)
def _leader_series(table, t, p, q, r):
    for s in range(t.shape[0]):
        leaders_at(table, t[s], p[s], q[s], r[s])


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
    t = np.ascontiguousarray(np.atleast_1d(np.asarray(t, dtype=float)))
    shape = (t.size, maneuver.n_leaders, 3)
    p, q, r = np.zeros(shape), np.zeros(shape), np.zeros(shape)
    _leader_series(leader_table(maneuver), t, p, q, r)
    return p, q, r


def max_leader_acceleration(
    maneuver: LeaderManeuver, horizon_s: float, grid_dt_s: float = 1e-3
) -> tuple[float, float, int]:
    """Largest ``||r_j(t)||_inf`` over a fine grid on [0, horizon].

    The leaders accelerate only inside the primitives' windows (the quintic blends and the
    weave's envelope are flat outside them), so only the windows are sampled, each at
    ``grid_dt_s`` or, for a window longer than 1000 s, at 10^6 points: the cost is bounded
    by the number of primitives, not by the horizon.

    Returns
    -------
    value : float, m/s^2
    time : float, s, where it occurs
    leader : int, 0-based leader index
    """
    best, best_t, best_j = 0.0, 0.0, 0
    for prim in maneuver.primitives:
        start, end = max(0.0, prim.start), min(horizon_s, prim.end)
        if not end > start:
            continue
        n = min(10**6, int(np.ceil((end - start) / grid_dt_s))) + 1
        step = (end - start) / (n - 1)
        for first in range(0, n, 20000):  # bounded memory
            t = start + step * np.arange(first, min(n, first + 20000))
            _, _, r = evaluate_leaders(maneuver, t)
            norm = np.abs(r).max(axis=2)
            k, j = np.unravel_index(np.argmax(norm), norm.shape)
            if norm[k, j] > best:
                best, best_t, best_j = float(norm[k, j]), float(t[k]), int(j)
    return best, best_t, best_j


def as_primitives(items: Sequence[Primitive]) -> tuple[Primitive, ...]:
    """Primitives in start order (the order in which targets chain)."""
    return tuple(sorted(items, key=lambda p: p.start))
