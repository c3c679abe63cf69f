"""The world drawn on matplotlib axes, shared by the figures and the animation: the leaders'
convex hull (a polygon, a segment or a point when degenerate; faces in 3-D) and the walls
and obstacles."""

from __future__ import annotations

import numpy as np  # noqa: E402


def hull_outline(points: np.ndarray) -> np.ndarray:
    """The convex hull of 2-D points as a closed polygon (K + 1, 2), counter-clockwise; a
    segment (3, 2: there and back) for collinear points, the point itself for one."""
    from scipy.spatial import ConvexHull, QhullError

    points = np.asarray(points, float)
    unique = np.unique(points, axis=0)
    if len(unique) == 1:
        return unique[[0, 0]]
    try:
        hull = ConvexHull(unique)
        ring = unique[hull.vertices]
    except QhullError:  # collinear: the segment between the extremes
        direction = unique[-1] - unique[0]
        s = (unique - unique[0]) @ direction
        ring = unique[[int(np.argmin(s)), int(np.argmax(s))]]
    return np.vstack([ring, ring[:1]])


def hull_faces(points: np.ndarray) -> list[np.ndarray]:
    """The convex hull of 3-D points as polygons (each (3, 3) or, for a flat set, one
    (K, 3) polygon; a segment or a point as a 2- or 1-vertex polygon)."""
    from scipy.spatial import ConvexHull, QhullError

    points = np.unique(np.asarray(points, float), axis=0)
    if len(points) <= 2:
        return [points]
    try:
        hull = ConvexHull(points)
        return [points[s] for s in hull.simplices]
    except QhullError:  # coplanar or collinear: the hull in the points' own plane
        center = points.mean(axis=0)
        _, sv, vt = np.linalg.svd(points - center)
        rank = int(np.sum(sv > 1e-9 * max(1.0, sv[0])))
        if rank <= 1:
            s = (points - center) @ vt[0]
            return [points[[int(np.argmin(s)), int(np.argmax(s))]]]
        plane = (points - center) @ vt[:2].T
        ring = hull_outline(plane)[:-1]
        return [center + ring @ vt[:2]]


def draw_barriers(ax, params: dict, plane: str = "xy") -> None:
    """Walls (segments as thick lines, half-spaces where they cut the plane) and obstacles
    (cylinders and spheres by their outline) in a 2-D view ``plane`` ("xy" or "xz")."""
    from matplotlib.patches import Circle, Rectangle

    axes = (0, 1) if plane == "xy" else (0, 2)
    for k, wall in enumerate(params.get("walls", [])):
        label = "walls" if k == 0 else None
        if "start" in wall:
            if plane != "xy":  # a vertical segment wall seen from the side: not drawn
                continue
            xs, ys = zip(wall["start"], wall["end"], strict=True)
            width = max(2.0, 72.0 * wall.get("thickness_m", 0.0) / 2.0)
            ax.plot(xs, ys, color="0.15", lw=width, solid_capstyle="round", label=label)
        else:
            n, c = np.asarray(wall["normal"], float), float(wall["offset_m"])
            m = n[list(axes)]
            if abs(m[0]) + abs(m[1]) > 1e-9:  # n . x = c where the plane's other axis is 0
                point = m * c / (m @ m)
                ax.axline(point, point + np.array([-m[1], m[0]]), color="0.15", lw=2.0,
                          label=label)  # fmt: skip
    for k, obstacle in enumerate(params.get("obstacles", [])):
        center, radius = np.asarray(obstacle["center"], float), obstacle["radius_m"]
        label = "obstacles" if k == 0 else None
        if plane == "xy" or obstacle.get("kind") == "sphere":
            patch = Circle(center[list(axes)], radius, color="0.35", alpha=0.6, label=label)
        else:  # a vertical cylinder seen from the side: a band
            lo, hi = ax.get_ylim()
            patch = Rectangle((center[0] - radius, lo - 1e3), 2 * radius, hi - lo + 2e3,
                              color="0.35", alpha=0.4, label=label)  # fmt: skip
        ax.add_patch(patch)


def draw_barriers_3d(ax, params: dict) -> None:
    from safehull.shapes import obstacle_surface

    zlim = ax.get_zlim()
    for obstacle in params.get("obstacles", []):
        xs, ys, zs = obstacle_surface(obstacle, zlim)
        ax.plot_surface(xs, ys, zs, color="0.35", alpha=0.3, linewidth=0)
    for wall in params.get("walls", []):
        if "start" in wall:
            (x0, y0), (x1, y1) = wall["start"], wall["end"]
            for z in zlim:
                ax.plot([x0, x1], [y0, y1], [z, z], color="0.15", lw=1.5)
            for x, y in ((x0, y0), (x1, y1)):
                ax.plot([x, x], [y, y], zlim, color="0.15", lw=1.5)
