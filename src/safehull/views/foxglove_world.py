"""The world in Foxglove's scene primitives: walls (slabs and wall boxes), obstacles
(cylinders, spheres), the leaders and their convex hull (edges and translucent faces), and
the small pose/point/stamp conversions the scene messages need."""

from __future__ import annotations

import math

import numpy as np

try:
    from foxglove import messages as fm
except ImportError:  # the optional extra
    raise ImportError(
        "Foxglove export and live view need foxglove-sdk: pip install 'safehull[foxglove]'"
    ) from None

from safehull.geometry import quat_xyzw_from_matrix
from safehull.views.scene import hull_faces

#: The frame everything is drawn in (the simulator's world, ENU, metres).
WORLD_FRAME = "world"

GREY = (0.35, 0.35, 0.35, 0.6)
DARK = (0.1, 0.1, 0.1, 1.0)
HULL_FACE = (0.2, 0.5, 0.9, 0.15)
#: A follower's ellipsoid while it has lost its margin to its nearest follower.
LOST_SHELL = (1.0, 0.1, 0.1, 0.45)


def color_of(rgba) -> fm.Color:
    r, g, b, a = (float(c) for c in rgba)
    return fm.Color(r=r, g=g, b=b, a=a)


def stamp_of(time_ns: int) -> fm.Timestamp:
    return fm.Timestamp(sec=int(time_ns) // 10**9, nsec=int(time_ns) % 10**9)


def point_of(p) -> fm.Point3:
    return fm.Point3(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def vector_of(p) -> fm.Vector3:
    return fm.Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def quaternion_of(rotation: np.ndarray | None) -> fm.Quaternion:
    """A rotation matrix (None: the identity) as Foxglove's quaternion."""
    q = (0.0, 0.0, 0.0, 1.0) if rotation is None else quat_xyzw_from_matrix(rotation)
    return fm.Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))


def pose_of(position, rotation: np.ndarray | None = None) -> fm.Pose:
    """A pose at ``position`` turned by a rotation matrix (None: not turned)."""
    return fm.Pose(position=vector_of(position), orientation=quaternion_of(rotation))


def plane_basis(n: np.ndarray) -> np.ndarray:
    """Two unit vectors (2, 3) spanning the plane normal to unit ``n``, so that they and
    ``n`` are a right-handed frame."""
    helper = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(helper, n)
    e1 /= np.linalg.norm(e1)
    return np.array([e1, np.cross(n, e1)])


def wall_cube(wall: dict, lo: np.ndarray, hi: np.ndarray) -> fm.CubePrimitive | None:
    """A wall as a box: a segment wall's box over the drawn height, or a half-space's plane
    ``normal . x = offset_m`` as a thin slab across the drawn region (lo, hi) centred on the
    plane's point nearest the region's middle. None for a zero normal."""
    z0, z1 = float(lo[2]), float(hi[2])
    if "start" in wall:
        a, b = np.asarray(wall["start"], float), np.asarray(wall["end"], float)
        thick = max(float(wall.get("thickness_m", 0.0)), 0.05)
        length = float(np.hypot(*(b - a))) + thick
        yaw = math.atan2(b[1] - a[1], b[0] - a[0])
        centre = np.array([*(0.5 * (a + b)), 0.5 * (z0 + z1)])
        c, s = math.cos(yaw), math.sin(yaw)
        rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        size = (length, thick, z1 - z0)
    else:
        n = np.asarray(wall["normal"], float)
        norm = float(np.linalg.norm(n))
        if norm == 0.0:
            return None
        n, offset = n / norm, float(wall["offset_m"]) / norm
        middle = 0.5 * (lo + hi)
        centre = middle - (n @ middle - offset) * n
        rotation = np.column_stack([*plane_basis(n), n])
        span = float(np.max(hi - lo))
        size = (span, span, 0.02)
    return fm.CubePrimitive(pose=pose_of(centre, rotation), size=vector_of(size),
                            color=color_of(GREY))  # fmt: skip


def obstacle_shape(obstacle: dict, lo: np.ndarray, hi: np.ndarray) -> dict:
    """An obstacle as SceneEntity keyword arguments: a sphere, or a vertical cylinder over
    the drawn height."""
    c, r = np.asarray(obstacle["center"], float), float(obstacle["radius_m"])
    if obstacle.get("kind") == "sphere":
        return {"spheres": [fm.SpherePrimitive(pose=pose_of(c), size=vector_of([2 * r] * 3),
                                               color=color_of(GREY))]}  # fmt: skip
    z0, z1 = float(lo[2]), float(hi[2])
    centre = np.array([c[0], c[1], 0.5 * (z0 + z1)])
    return {"cylinders": [fm.CylinderPrimitive(
        pose=pose_of(centre), size=vector_of([2 * r, 2 * r, z1 - z0]), bottom_scale=1.0,
        top_scale=1.0, color=color_of(GREY))]}  # fmt: skip


def world_entities(params: dict, lo, hi, stamp) -> list[fm.SceneEntity]:
    """A run's walls (``wall_k``) and obstacles (``obstacle_k``), 1-based as in the file."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    entities = []
    for k, wall in enumerate(params.get("walls", [])):
        cube = wall_cube(wall, lo, hi)
        if cube is not None:
            entities.append(fm.SceneEntity(timestamp=stamp, frame_id=WORLD_FRAME,
                                           id=f"wall_{k + 1}", cubes=[cube]))  # fmt: skip
    for k, obstacle in enumerate(params.get("obstacles", [])):
        entities.append(fm.SceneEntity(timestamp=stamp, frame_id=WORLD_FRAME,
                                       id=f"obstacle_{k + 1}",
                                       **obstacle_shape(obstacle, lo, hi)))  # fmt: skip
    return entities


def follower_entity(i: int, x, rotation, rgba, diameters, stamp, shell=None) -> fm.SceneEntity:
    """Follower ``i`` (0-based; id ``follower_{i+1}``): its downwash ellipsoid (world-aligned,
    diameters D_s (1, 1, l): two touch exactly when ||Lambda^-1 x_ij|| = D_s), translucent in
    its colour or ``shell``; its body (turned by ``rotation``); its number."""
    r, g, b = (float(c) for c in rgba[:3])
    return fm.SceneEntity(
        timestamp=stamp, frame_id=WORLD_FRAME, id=f"follower_{i + 1}",
        spheres=[
            fm.SpherePrimitive(pose=pose_of(x), size=vector_of(diameters),
                               color=color_of(shell or (r, g, b, 0.2))),
            fm.SpherePrimitive(pose=pose_of(x, rotation), size=vector_of([0.15] * 3),
                               color=color_of((r, g, b, 1.0))),
        ],
        texts=[fm.TextPrimitive(pose=pose_of(np.asarray(x) + [0.0, 0.0, 0.3]), billboard=True,
                                font_size=14.0, scale_invariant=True, text=str(i + 1),
                                color=color_of(DARK))],
    )  # fmt: skip


def leader_entities(p: np.ndarray, stamp, transforms: list) -> list[fm.SceneEntity]:
    """The leaders (``leaders``: a sphere each) and their convex hull (``leader_hull``:
    edges, and faces where it has any); appends world -> leader_j to ``transforms``."""
    finite = p[np.all(np.isfinite(p), axis=1)]
    size = vector_of([0.25] * 3)
    spheres = [fm.SpherePrimitive(pose=pose_of(pj), color=color_of(DARK), size=size)
               for pj in finite]  # fmt: skip
    for j, pj in enumerate(p):
        if np.all(np.isfinite(pj)):
            transforms.append(fm.FrameTransform(
                timestamp=stamp, parent_frame_id=WORLD_FRAME, child_frame_id=f"leader_{j + 1}",
                translation=vector_of(pj), rotation=fm.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
            ))  # fmt: skip
    leaders = fm.SceneEntity(timestamp=stamp, frame_id=WORLD_FRAME, id="leaders",
                             spheres=spheres)  # fmt: skip
    if len(finite) == 0:
        return [leaders]
    edges, triangles = [], []
    for face in hull_faces(finite):
        ring = [*face, face[0]] if len(face) > 2 else list(face)
        for a, b in zip(ring[:-1], ring[1:], strict=True):
            edges += [point_of(a), point_of(b)]
        for k in range(1, len(face) - 1):  # a fan over the (convex) face
            triangles += [point_of(face[0]), point_of(face[k]), point_of(face[k + 1])]
    lines = [
        fm.LinePrimitive(
            type=fm.LinePrimitiveLineType.LineList,
            thickness=2.0,
            scale_invariant=True,
            points=edges,
            color=color_of(DARK),
        )
    ]
    faces = (
        [fm.TriangleListPrimitive(points=triangles, color=color_of(HULL_FACE))]
        if triangles
        else None
    )
    hull = fm.SceneEntity(timestamp=stamp, frame_id=WORLD_FRAME, id="leader_hull",
                          lines=lines, triangles=faces)  # fmt: skip
    return [leaders, hull]
