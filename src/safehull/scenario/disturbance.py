"""The scenario's disturbance section: the model (16), the fan and their bounds."""

from __future__ import annotations

import numpy as np

from safehull.config.schema import (
    ScenarioConfig,
)
from safehull.plant.disturbance import Fan, fan_bounds, no_fan, sinusoid_sum


def build_disturbance(cfg: ScenarioConfig, problems):
    """The disturbance model (16), the fan, and their bounds Delta_bar, Delta_dot_bar."""
    n = cfg.team.n_followers
    rng = np.random.default_rng(cfg.seed)
    dc = cfg.disturbance
    disturbance = sinusoid_sum(
        n,
        constant=dc.constant,
        sinusoids=[(s.amplitude, s.frequency, s.phase_multiplier) for s in dc.sinusoids],
        follower_phase_step=dc.follower_phase_step,
        follower_phase_offset=dc.follower_phase_offset,
        random_rms=None if dc.random is None else dc.random.rms,
        random_band=(0.1, 2.0) if dc.random is None else tuple(dc.random.band),
        random_components=16 if dc.random is None else dc.random.components,
        rng=rng,
    )
    if dc.random is not None and dc.random.band[1] <= dc.random.band[0]:
        problems.append(("disturbance.random.band", "needs [low, high] with low < high"))
    fan = no_fan()
    if dc.fan is not None:
        fc = dc.fan
        direction = np.asarray(fc.direction, float)
        if np.linalg.norm(direction) == 0.0:
            problems.append(("disturbance.fan.direction", "must not be zero"))
            direction = np.array([1.0, 0.0, 0.0])
        fan = Fan(
            True,
            np.asarray(fc.position, float),
            direction / np.linalg.norm(direction),
            float(fc.strength),
            float(fc.radius_m),
            float(fc.onset_m),
            np.array([g.amplitude for g in fc.gusts] or [0.0]),
            np.array([g.frequency for g in fc.gusts] or [0.0]),
            np.array([g.phase for g in fc.gusts] or [0.0]),
        )
    fan_bar, fan_rate_bar = fan_bounds(fan, dc.fan.speed_bound_mps if dc.fan else 0.0)
    delta_bar = disturbance.bound() + fan_bar
    delta_rate_bar = disturbance.rate_bound() + fan_rate_bar
    return disturbance, fan, delta_bar, delta_rate_bar
