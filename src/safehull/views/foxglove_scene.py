"""A run as Foxglove sees it: the channels (Foxglove's well-known schemas for the 3-D scene,
frames and poses; JSON for the plotted series) and one sample of the team as messages on
them. Shared by the MCAP export (:mod:`.mcap_export`) and the live WebSocket view
(:mod:`.foxglove_live`); ``foxglove-sdk`` is the optional extra ``safehull[foxglove]``."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from safehull.views.foxglove_world import (
    LOST_SHELL,
    WORLD_FRAME,
    follower_entity,
    leader_entities,
    pose_of,
    quaternion_of,
    stamp_of,
    vector_of,
    world_entities,
)

#: Topic -> (what it carries, the schema's name), in the order the channels are made.
TOPICS = {
    "/world": ("walls and obstacles, once", "foxglove.SceneUpdate"),
    "/team": ("followers' ellipsoids, leaders, the leaders' hull", "foxglove.SceneUpdate"),
    "/tf": ("world -> follower_i and leader_j", "foxglove.FrameTransforms"),
    "/followers/poses": ("every follower's pose", "foxglove.PosesInFrame"),
    "/followers/points": (
        "every follower as a point (x, y, z, pair_margin, follower)",
        "foxglove.PointCloud",
    ),
    "/safety": ("margins to the nearest follower, wall, obstacle (m)", "safehull.Safety"),
    "/inputs": ("applied and nominal inputs, the filter's change (m/s^2)", "safehull.Inputs"),
    "/filter": (
        "which followers' commands the filter changed, or found infeasible",
        "safehull.Filter",
    ),
    "/observers": ("ESO and FTO estimation errors (evaluation only)", "safehull.Observers"),
}


#: Up to this many followers each is a scene entity (ellipsoid, body, number), a frame and a
#: pose; a larger team is drawn by ``/followers/points`` alone (one packed message per
#: sample: a 1000-follower export went from 65 us to a few per follower-sample).
ENTITY_FOLLOWERS = 200

#: The fields of a point of ``/followers/points``, float32 each.
POINT_FIELDS = ("x", "y", "z", "pair_margin", "follower")


def _array_schema(name: str, fields: dict[str, str]) -> dict:
    """A JSON schema of an object of per-follower number lists (and a time, s)."""
    props = {"t_s": {"type": "number", "description": "run time, s"}}
    for key, description in fields.items():
        props[key] = {"type": "array", "items": {"type": "number"}, "description": description}
    return {"title": name, "type": "object", "properties": props}


JSON_SCHEMAS = {
    "/safety": _array_schema(
        "safehull.Safety",
        {
            "pair_margin_m": "||Lambda^-1 x_ij|| - D_s to the nearest follower j (per follower)",
            "nearest_follower": "that follower, 1-based (0: none)",
            "wall_margin_m": "clearance of the ellipsoid to the nearest wall",
            "obstacle_margin_m": "clearance of the ellipsoid to the nearest obstacle",
            "min_margin_m": "the smallest of the above over the team (one value)",
        },
    ),
    "/inputs": _array_schema(
        "safehull.Inputs",
        {
            "u_m_s2": "applied input u_i* of (2), x y z per follower, flattened",
            "u_nominal_m_s2": "nominal input of (41), x y z per follower, flattened",
            "filter_change_m_s2": "||u_i* - u_bar_i|| per follower",
        },
    ),
    "/filter": _array_schema(
        "safehull.Filter",
        {
            "modified": "1 where the filter changed the command",
            "infeasible": "1 where the QP was infeasible",
        },
    ),
    "/observers": _array_schema(
        "safehull.Observers",
        {
            "eso_error_m_s2": "||Delta_i - Delta_hat_i|| of (17)",
            "fto_error_m_s": "||v_id - v_hat_id|| of (24)",
        },
    ),
}


@dataclass
class TeamSample:
    """One sample of the team, as a result or a flight log holds it (None: not known).

    Attributes
    ----------
    t : float, run time, s
    x : (N, 3) follower positions, m
    leader_p : (M, 3) leader positions, m
    attitude : (N, 3, 3) body-to-world rotations, or None (point-mass plants)
    pair_margin, wall_margin, obstacle_margin : (N,) m; nearest_follower : (N,) 1-based
    u, u_nominal : (N, 3) m/s^2
    modified, infeasible : (N,) bool
    eso_error, fto_error : (N,) m/s^2 and m/s
    """

    t: float
    x: np.ndarray
    leader_p: np.ndarray
    attitude: np.ndarray | None = None
    pair_margin: np.ndarray | None = None
    nearest_follower: np.ndarray | None = None
    wall_margin: np.ndarray | None = None
    obstacle_margin: np.ndarray | None = None
    u: np.ndarray | None = None
    u_nominal: np.ndarray | None = None
    modified: np.ndarray | None = None
    infeasible: np.ndarray | None = None
    eso_error: np.ndarray | None = None
    fto_error: np.ndarray | None = None


def _rgba(color, alpha: float = 1.0):
    from matplotlib.colors import to_rgba

    r, g, b, _ = to_rgba(color)
    return r, g, b, alpha


def _listed(values) -> list[float] | None:
    """Finite numbers as they are, the rest as None (JSON has no inf or NaN)."""
    if values is None:
        return None
    return [float(v) if math.isfinite(v) else None for v in np.asarray(values, float).ravel()]


class TeamChannels:
    """The channels of :data:`TOPICS` in one Foxglove context, and the messages of a run.

    Parameters
    ----------
    context : foxglove.Context, the sink binding (an MCAP file, a WebSocket server)
    params : a result's ``params`` (n_followers, safe_distance_m, downwash_scale, walls,
        obstacles)
    bounds : (lo, hi) of the region drawn, (3,) each, m: sizes the half-space walls and the
        obstacles' height
    """

    def __init__(self, context, params: dict, bounds: tuple[np.ndarray, np.ndarray]):
        import foxglove
        from foxglove import channels

        from safehull.views.style import follower_colors

        self.params = params
        self.n = int(params["n_followers"])
        self.lo, self.hi = (np.asarray(b, float) for b in bounds)
        self.diameters = float(params.get("safe_distance_m", 0.0)) * np.array(
            [1.0, 1.0, float(params.get("downwash_scale", 1.0))]
        )
        self.colors = [_rgba(c) for c in follower_colors(self.n)]
        self.world = channels.SceneUpdateChannel("/world", context=context)
        self.team = channels.SceneUpdateChannel("/team", context=context)
        self.tf = channels.FrameTransformsChannel("/tf", context=context)
        self.poses = channels.PosesInFrameChannel("/followers/poses", context=context)
        self.points = channels.PointCloudChannel("/followers/points", context=context)
        self.series = {
            topic: foxglove.Channel(topic, schema=schema, context=context)
            for topic, schema in JSON_SCHEMAS.items()
        }

    def log_world(self, time_ns: int) -> None:
        """Walls and obstacles as entities that never expire (``/world``)."""
        from foxglove import messages as fm

        entities = world_entities(self.params, self.lo, self.hi, stamp_of(time_ns))
        self.world.log(fm.SceneUpdate(entities=entities), log_time=time_ns)

    def log_sample(self, time_ns: int, sample: TeamSample) -> None:
        """The team at one sample on every channel. A follower whose position is not finite
        (lost, diverged) is left out of the scene, the frames and the points; its pose stays
        in ``/followers/poses`` (index = follower - 1) with NaN coordinates. Past
        ENTITY_FOLLOWERS followers, only the points draw them."""
        from foxglove import messages as fm

        stamp = stamp_of(time_ns)
        x = np.asarray(sample.x, float)
        entities, transforms = [], []
        if self.n <= ENTITY_FOLLOWERS:
            self._log_followers(stamp, time_ns, x, sample, entities, transforms)
        entities.extend(leader_entities(np.asarray(sample.leader_p, float), stamp, transforms))
        self.team.log(fm.SceneUpdate(entities=entities), log_time=time_ns)
        self.tf.log(fm.FrameTransforms(transforms=transforms), log_time=time_ns)
        self._log_points(stamp, time_ns, x, sample.pair_margin)
        self._log_series(time_ns, sample)

    def _log_followers(self, stamp, time_ns, x, sample, entities, transforms) -> None:
        from foxglove import messages as fm

        attitude = None if sample.attitude is None else np.asarray(sample.attitude, float)
        margin = sample.pair_margin
        poses = []
        for i in range(self.n):
            if not np.all(np.isfinite(x[i])):
                poses.append(pose_of(np.full(3, np.nan)))
                continue
            rotation = attitude[i] if attitude is not None else None
            if rotation is not None and not np.all(np.isfinite(rotation)):
                rotation = None
            shell = LOST_SHELL if margin is not None and margin[i] < 0.0 else None
            entities.append(follower_entity(i, x[i], rotation, self.colors[i], self.diameters,
                                            stamp, shell))  # fmt: skip
            transforms.append(fm.FrameTransform(
                timestamp=stamp, parent_frame_id=WORLD_FRAME, child_frame_id=f"follower_{i + 1}",
                translation=vector_of(x[i]), rotation=quaternion_of(rotation),
            ))  # fmt: skip
            poses.append(pose_of(x[i], rotation))
        self.poses.log(fm.PosesInFrame(timestamp=stamp, frame_id=WORLD_FRAME, poses=poses),
                       log_time=time_ns)  # fmt: skip

    def _log_points(self, stamp, time_ns, x, margin) -> None:
        """The followers as one packed float32 cloud: x, y, z, pair_margin (NaN: none),
        follower (1-based), 20 bytes a point."""
        from foxglove import messages as fm

        m = np.full(self.n, np.nan) if margin is None else np.asarray(margin, float)
        with np.errstate(over="ignore", invalid="ignore"):  # a diverging run's 1e300 m
            rows = np.column_stack([x, m, np.arange(1, self.n + 1)]).astype("<f4")
        rows = rows[np.all(np.isfinite(rows[:, :3]), axis=1)]
        rows[~np.isfinite(rows[:, 3]), 3] = np.nan
        fields = [fm.PackedElementField(name=name, offset=4 * k,
                                        type=fm.PackedElementFieldNumericType.Float32)
                  for k, name in enumerate(POINT_FIELDS)]  # fmt: skip
        cloud = fm.PointCloud(timestamp=stamp, frame_id=WORLD_FRAME, pose=pose_of((0, 0, 0)),
                              point_stride=4 * len(POINT_FIELDS), fields=fields,
                              data=rows.tobytes())  # fmt: skip
        self.points.log(cloud, log_time=time_ns)

    def _log_series(self, time_ns: int, s: TeamSample) -> None:
        t = float(s.t)
        margins = [m for m in (s.pair_margin, s.wall_margin, s.obstacle_margin) if m is not None]
        finite = [v for m in margins for v in np.asarray(m, float) if math.isfinite(v)]
        self.series["/safety"].log(
            {
                "t_s": t,
                "pair_margin_m": _listed(s.pair_margin),
                "nearest_follower": _listed(s.nearest_follower),
                "wall_margin_m": _listed(s.wall_margin),
                "obstacle_margin_m": _listed(s.obstacle_margin),
                "min_margin_m": [min(finite)] if finite else [],
            },
            log_time=time_ns,
        )
        if s.u is not None:
            change = (
                np.linalg.norm(np.asarray(s.u) - np.asarray(s.u_nominal), axis=-1)
                if s.u_nominal is not None
                else None
            )
            self.series["/inputs"].log(
                {
                    "t_s": t,
                    "u_m_s2": _listed(s.u),
                    "u_nominal_m_s2": _listed(s.u_nominal),
                    "filter_change_m_s2": _listed(change),
                },
                log_time=time_ns,
            )
        if s.modified is not None:
            self.series["/filter"].log(
                {"t_s": t, "modified": _listed(s.modified), "infeasible": _listed(s.infeasible)},
                log_time=time_ns,
            )
        if s.eso_error is not None or s.fto_error is not None:
            self.series["/observers"].log(
                {
                    "t_s": t,
                    "eso_error_m_s2": _listed(s.eso_error),
                    "fto_error_m_s": _listed(s.fto_error),
                },
                log_time=time_ns,
            )


def time_ns(t_s: float) -> int:
    """A run time (s) as the nanoseconds Foxglove stamps messages with."""
    return int(round(float(t_s) * 1e9))
