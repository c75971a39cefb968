"""The PyBullet side of a planar world: one client, static obstacles, a kinematic robot prism.

Each environment owns one :class:`BulletScene`, hence one physics client; every PyBullet call
passes its ``physicsClientId`` so that several environments in one process never interfere.
Obstacles come from a :class:`~envs.world_map.WorldMap`: boxes are ``GEOM_BOX``; circles (tree
trunks) are vertical capsules whose straight part spans every height the robot and the lidar
occupy, so in that slab they are exactly cylinders, while Bullet intersects rays with them
analytically (about three times faster than its GJK cylinder test; a GUI shows cylinders).
"""

from __future__ import annotations

import logging
import os
import sys

import numpy as np
import pybullet as p

from sos_safety import ConfigError, Pose2D, Shape

from .robots import prism_vertices
from .world_map import WorldMap

logger = logging.getLogger(__name__)

#: Collision filter group of the robot; lidar rays skip it.
ROBOT_GROUP = 4
ROBOT_Z = (0.05, 0.35)  # the prism's height range above the floor, metres
OBSTACLE_HEIGHT = 1.0
TRUNK_HEIGHT = 2.0


class BulletScene:
    """A PyBullet client holding one world and one robot."""

    def __init__(self, gui: bool = False):
        self.gui = gui
        if (
            gui
            and sys.platform.startswith("linux")
            and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
        ):
            # PyBullet would print "cannot connect to X server" and end the whole process.
            raise ConfigError("render_mode='human' needs a display (DISPLAY is not set); use render_mode='rgb_array'")
        self.client = p.connect(p.GUI if gui else p.DIRECT)
        if self.client < 0:
            raise RuntimeError("could not connect to PyBullet")
        if gui:
            p.configureDebugVisualizer(p.COV_ENABLE_GUI, 0, physicsClientId=self.client)
        self.robot_id: int | None = None
        self.obstacle_ids: np.ndarray = np.zeros(0, dtype=int)
        self.world: WorldMap | None = None

    # ------------------------------------------------------------------------------------------
    def build(self, world: WorldMap, robot: Shape) -> None:
        """Clear the client and create the obstacles of ``world`` and the robot prism."""
        c = self.client
        p.resetSimulation(physicsClientId=c)
        ids: list[int] = []
        grey = [0.35, 0.35, 0.35, 1.0]
        for x, y, r in world.circles:
            col = p.createCollisionShape(p.GEOM_CAPSULE, radius=float(r), height=TRUNK_HEIGHT, physicsClientId=c)
            vis = -1
            if self.gui:
                vis = p.createVisualShape(
                    p.GEOM_CYLINDER,
                    radius=float(r),
                    length=TRUNK_HEIGHT,
                    rgbaColor=[0.45, 0.3, 0.2, 1],
                    physicsClientId=c,
                )
            ids.append(p.createMultiBody(0, col, vis, basePosition=[x, y, TRUNK_HEIGHT / 2], physicsClientId=c))
        for x, y, hx, hy, yaw in world.boxes:
            half = [float(hx), float(hy), OBSTACLE_HEIGHT / 2]
            col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
            vis = (
                p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=grey, physicsClientId=c) if self.gui else -1
            )
            orn = p.getQuaternionFromEuler([0.0, 0.0, float(yaw)])
            ids.append(
                p.createMultiBody(
                    0, col, vis, basePosition=[x, y, OBSTACLE_HEIGHT / 2], baseOrientation=orn, physicsClientId=c
                )
            )
        self.obstacle_ids = np.array(ids, dtype=int)
        z0, z1 = ROBOT_Z
        mid = 0.5 * (z0 + z1)
        verts = prism_vertices(robot, z0 - mid, z1 - mid)
        col = p.createCollisionShape(p.GEOM_MESH, vertices=verts, physicsClientId=c)
        vis = -1
        if self.gui:
            vis = p.createVisualShape(p.GEOM_MESH, vertices=verts, rgbaColor=[0.85, 0.2, 0.2, 1], physicsClientId=c)
        self.robot_id = p.createMultiBody(0, col, vis, basePosition=[0, 0, mid], physicsClientId=c)
        p.setCollisionFilterGroupMask(self.robot_id, -1, ROBOT_GROUP, 0, physicsClientId=c)
        self._robot_z = mid
        self.world = world  # its obstacles are in the order of obstacle_ids

    def set_robot_pose(self, pose: Pose2D) -> None:
        orn = (0.0, 0.0, float(np.sin(pose.yaw / 2)), float(np.cos(pose.yaw / 2)))
        p.resetBasePositionAndOrientation(
            self.robot_id, [pose.x, pose.y, self._robot_z], orn, physicsClientId=self.client
        )

    def clearance(self, pose: Pose2D, robot_radius: float) -> float:
        """Distance from the robot prism (at ``pose``, already set) to the nearest obstacle, by
        PyBullet closest-point queries; negative when they overlap (see :meth:`body_clearance`)."""
        return self.body_clearance(self.robot_id, pose.translation, robot_radius)[0]

    def body_clearance(self, body: int, origin: np.ndarray, reach: float) -> tuple[float, set[int]]:
        """Smallest distance from ``body`` (all its links) to any obstacle, and the links in contact.

        Exact up to Bullet's collision margins. ``origin`` is a planar point inside the body and
        no point of the body is farther than ``reach`` from it. Obstacles span every height the
        body occupies, so with ``d_k`` the origin's planar distance to obstacle ``k`` the clearance
        is at most ``min_k d_k``, where the search starts, and an obstacle with ``d_k - reach``
        above the best distance found so far cannot be nearer; the others are queried nearest
        first by ``p.getClosestPoints`` within the best distance so far.
        """
        if self.world is None or self.world.n_obstacles == 0:
            return float("inf"), set()
        d = self.world.obstacle_distances(origin)[0]
        order = np.argsort(d)
        best, links = float(d[order[0]]), set()
        for k in order:
            if d[k] - reach > best:
                break
            obstacle = int(self.obstacle_ids[k])
            for pt in p.getClosestPoints(body, obstacle, max(best, 0.0) + 1e-3, physicsClientId=self.client):
                best = min(best, pt[8])
                if pt[8] <= 0.0:
                    links.add(pt[3])
        return float(best), links

    def close(self) -> None:
        if self.client is not None and self.client >= 0:
            try:
                p.disconnect(physicsClientId=self.client)
            except p.error:  # already disconnected (e.g. the GUI window was closed)
                pass
            self.client = -1
