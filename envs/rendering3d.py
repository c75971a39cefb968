"""Two orthogonal projections of a 3D world (top: x-y, side: x-z) with the body drawn along a path.

Used by :meth:`envs.forest3d.Forest3DEnv.render` (``render_mode="rgb_array"``) and the
``sos-nav forest3d`` report. Matplotlib with the Agg backend (no display needed).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial import ConvexHull

from sos_safety import Pose3D, Shape

from .world_map3d import WorldMap3D


def body_outline(robot: Shape, pose: Pose3D, axes: tuple[int, int], n: int = 400) -> np.ndarray:
    """The outline ``(k, 2)`` of the body at ``pose`` projected on the plane of ``axes``."""
    points = pose.transform(robot.boundary(n))[:, list(axes)]
    return points[ConvexHull(points).vertices]


def draw_projections(
    axes_pair,
    world: WorldMap3D,
    robot: Shape,
    poses: Sequence[Pose3D],
    *,
    trajectory: np.ndarray | None = None,
    route: np.ndarray | None = None,
    body_every: int = 20,
    color="tab:red",
    label: str | None = None,
) -> None:
    """Draw ``world`` on two matplotlib axes (top ``x-y``, side ``x-z``), the trajectory and the
    body's outline at every ``body_every``-th pose of ``poses``."""
    from matplotlib.patches import Circle, Polygon, Rectangle

    top, side = axes_pair
    lo, hi = world.bounds
    for x, y, r, z0, z1 in world.cylinders:
        top.add_patch(Circle((x, y), r, color="0.35", lw=0))
        side.add_patch(Rectangle((x - r, z0), 2 * r, z1 - z0, color="0.35", alpha=0.35, lw=0))
    for x, y, z, r in world.spheres:
        top.add_patch(Circle((x, y), r, color="tab:green", alpha=0.35, lw=0))
        side.add_patch(Circle((x, z), r, color="tab:green", alpha=0.35, lw=0))
    for ax, (i, j) in ((top, (0, 1)), (side, (0, 2))):
        if route is not None and len(route) >= 2:
            ax.plot(route[:, i], route[:, j], "k--", lw=0.7, alpha=0.6)
        if trajectory is not None and len(trajectory):
            ax.plot(trajectory[:, i], trajectory[:, j], color=color, lw=1.1, label=label if ax is top else None)
        for pose in list(poses)[::body_every]:
            ax.add_patch(Polygon(body_outline(robot, pose, (i, j)), fill=False, ec=color, lw=0.6))
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[j], hi[j])
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel(("x", "y", "z")[j] + " (m)")


def render_projections(
    world: WorldMap3D, robot: Shape, pose: Pose3D, trajectory: np.ndarray | None = None, dpi: int = 80
) -> np.ndarray:
    """An RGB image ``(H, W, 3)`` ``uint8``: the top and side projections with the body at ``pose``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    size = world.size
    fig, axes = plt.subplots(2, 1, figsize=(10, 10 * (size[1] + size[2]) / size[0] + 1.0), dpi=dpi)
    draw_projections(axes, world, robot, [pose], trajectory=trajectory, body_every=1)
    fig.tight_layout()
    fig.canvas.draw()
    image = np.asarray(fig.canvas.buffer_rgba())[:, :, :3].copy()
    plt.close(fig)
    return image
