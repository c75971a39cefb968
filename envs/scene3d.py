"""The PyBullet side of a 3D world: one client, static obstacles, a kinematic free-flying body.

Each environment owns one :class:`BulletScene3D`, hence one physics client; every PyBullet call
passes its ``physicsClientId`` so that several environments in one process never interfere.
From a :class:`~envs.world_map3d.WorldMap3D`:

* the boundary (ground, ceiling, four walls) is six ``GEOM_PLANE`` half-spaces on the faces of
  the bounds, facing in. Planes rather than box slabs because Bullet intersects rays with a
  plane exactly (measured: 1e-15 m), while a ray against a box stops up to 1 mm short of it (see
  below); the robot stays inside the bounds, so a plane's infinite extent changes nothing;
* cylinders are ``GEOM_CYLINDER`` (exact finite cylinders), spheres ``GEOM_SPHERE``;
* the robot: a :class:`~sos_safety.Box` is a ``GEOM_BOX`` (exact), any other polyhedron a
  ``GEOM_MESH`` of its vertices (exact), any other shape (an :class:`~sos_safety.Ellipsoid`) a
  convex ``GEOM_MESH`` that *contains* the body (:func:`circumscribed_vertices`): every contact
  of the true body is a contact of the mesh, so the clearance errs on the safe side, by at most
  :attr:`BulletScene3D.robot_mesh_error` (about 1 mm for the default ellipsoid).

Collision margins (what remains of Bullet's "rounded" shapes), measured with
``getClosestPoints`` and ``rayTestBatch`` (``tests/envs/test_scene3d.py``):

* the robot's margin is 0: its closest points are exact (a box against spheres and planes to
  1e-9 m in the tests; a margin would round the box's edges or pad the mesh). Bullet's ray cast
  misses most boxes and meshes of margin 0, which does not matter here: rays skip the robot;
* a sphere's margin is its radius (exact); a cylinder keeps ``OBSTACLE_MARGIN = 1e-4`` m (its
  rims are rounded by that much, so a distance to a rim reads up to ``(sqrt 2 - 1) 1e-4`` m
  long). Margin 0 is allowed but breaks Bullet's ray cast against cylinders (measured: 4 % of
  rays that hit a cylinder missed it);
* rays: Bullet's ray-convex cast (``btSubsimplexConvexCast``) stops once the ray point is within
  ``RAY_TOLERANCE = 1 mm`` of a sphere, cylinder or box, never inside it. So a return lies
  outside every obstacle within 1 mm of its surface (its range short of the exact entry by at
  most ``1 mm / cos`` of the angle of incidence: centimetres for grazing rays), a ray passing
  within 1 mm of an obstacle may return on it, and a ray that enters an obstacle always returns.
  Planes are exact. Rays starting inside an obstacle are ill-defined in Bullet. Measured on
  3,600 rays (a third grazing): hit points at signed distance -3.3e-6 .. 1.0e-3 m from the
  surface, 3 returns from rays passing within 1 mm, no ray that enters an obstacle lost, plane
  hits exact to 2e-15 m; on non-grazing obstacle hits the range error has median 5e-5 m and is
  below 1e-6 m for only 17 % of them (so Bullet is not exact to 1e-6 there).

Building is PyBullet-bound: about 0.2 ms per static body even in batches (``createMultiBody``
with ``batchPositions``, one per obstacle size), about 0.2 s for the default forest's ~870.
"""

from __future__ import annotations

import logging
import os
import sys

import numpy as np
import pybullet as p
from scipy.spatial import ConvexHull, HalfspaceIntersection

from sos_safety import Box, ConfigError, Ellipsoid, GeometryError, InputError, Polyhedron, Pose3D, Shape3D
from sos_safety.geometry3d import fibonacci_sphere

from .forest3d_world import point_cylinder_distance
from .scene import ROBOT_GROUP
from .world_map3d import WorldMap3D

logger = logging.getLogger(__name__)

#: Collision margin of the cylinders (smallest that keeps Bullet's ray cast against them sound), m.
OBSTACLE_MARGIN = 1e-4
#: A ray return lies outside the obstacle it hit within this distance of its surface, m.
RAY_TOLERANCE = 1e-3
#: Directions whose tangent planes bound a circumscribed robot mesh.
MESH_DIRECTIONS = 768
#: Names of the six boundary faces, in scene order.
BOUNDARY_FACES = ("ground", "ceiling", "wall x-", "wall x+", "wall y-", "wall y+")
#: Rays other than the robot's (mask of ``rayTestBatch``).
RAY_MASK = 0xFFFF & ~ROBOT_GROUP


def rotation_to_quaternion(R: np.ndarray) -> tuple[float, float, float, float]:
    """The unit quaternion ``(x, y, z, w)`` (PyBullet's order) of a rotation matrix.

    Args:
        R: ``(3, 3)`` rotation matrix.

    Returns:
        ``(x, y, z, w)``, computed from the largest of the four candidates (Shepperd's method,
        accurate for every rotation).
    """
    m = np.asarray(R, dtype=float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    cand = (tr, m[0, 0], m[1, 1], m[2, 2])
    k = int(np.argmax(cand))
    if k == 0:
        s = 2.0 * np.sqrt(max(1.0 + tr, 0.0))
        q = ((m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s)
    elif k == 1:
        s = 2.0 * np.sqrt(max(1.0 + m[0, 0] - m[1, 1] - m[2, 2], 0.0))
        q = (0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s)
    elif k == 2:
        s = 2.0 * np.sqrt(max(1.0 + m[1, 1] - m[0, 0] - m[2, 2], 0.0))
        q = ((m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s)
    else:
        s = 2.0 * np.sqrt(max(1.0 + m[2, 2] - m[0, 0] - m[1, 1], 0.0))
        q = ((m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s)
    return float(q[0]), float(q[1]), float(q[2]), float(q[3])


def _ellipsoid_excess(vertices: np.ndarray, semi_axes: np.ndarray) -> float:
    """Largest distance from ``vertices`` (outside or on it) to the ellipsoid, exactly: the
    nearest point is ``a_i^2 v_i / (a_i^2 + lam)`` with ``sum (a_i v_i / (a_i^2 + lam))^2 = 1``,
    ``lam >= 0`` found by bisection (the sum decreases in ``lam``)."""
    a2 = semi_axes**2
    lo, hi = np.zeros(len(vertices)), np.full(len(vertices), 4.0 * float(np.abs(vertices).max()) * semi_axes.max())
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        outside = ((vertices * semi_axes / (a2 + mid[:, None])) ** 2).sum(axis=1) > 1.0
        lo, hi = np.where(outside, mid, lo), np.where(outside, hi, mid)
    nearest = vertices * a2 / (a2 + hi[:, None])
    return float(np.linalg.norm(vertices - nearest, axis=1).max())


def circumscribed_vertices(shape: Shape3D, n_directions: int = MESH_DIRECTIONS) -> tuple[np.ndarray, float]:
    """Vertices of a convex polyhedron that contains ``shape``, and how far it reaches beyond it.

    A shape with a closed-form support function ``h`` is bounded by the tangent planes
    ``d . x <= h(d)`` on ``n_directions`` directions (their intersection contains the body
    exactly). For an :class:`~sos_safety.Ellipsoid` the directions are the surface normals at
    ``a * u`` for Fibonacci points ``u`` (dense where the surface is flat, where a tangent
    polyhedron reaches farthest), and the excess is exact (the largest vertex-to-ellipsoid
    distance); for other shapes they are ``n_directions / 2`` Fibonacci directions and the facet
    normals of the hull of ``2 n_directions`` surface samples (which bevel edges), and the excess
    is estimated by the largest ``d . v - h(d)`` over 20,000 directions. A polyhedron is returned as it is (excess 0).
    A shape without a support function is bounded by the convex hull of ``8 n_directions``
    surface samples (containment then only as good as the sampling; excess reported as NaN).

    Args:
        shape: the robot body (body frame).
        n_directions: number of tangent planes.

    Returns:
        ``(vertices (V, 3), excess)`` with excess the Hausdorff distance from the polyhedron to the body, m.

    Raises:
        ConfigError: ``n_directions`` below 32.
    """
    if isinstance(n_directions, bool) or not isinstance(n_directions, int) or n_directions < 32:
        raise ConfigError(f"n_directions must be an integer >= 32, got {n_directions!r}")
    if isinstance(shape, Polyhedron):
        return np.asarray(shape.vertices, dtype=float).copy(), 0.0
    is_ellipsoid = isinstance(shape, Ellipsoid)
    if is_ellipsoid:
        semi = np.asarray(shape.semi_axes, dtype=float)
        d = fibonacci_sphere(n_directions) / semi
    else:
        samples = np.asarray(shape.boundary(2 * n_directions), dtype=float)
        facets = ConvexHull(samples).equations[:, :3]
        d = np.vstack([fibonacci_sphere(n_directions // 2), np.unique(np.round(facets, 12), axis=0)])
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    h = shape.support(d)
    if h is None:
        samples = shape.boundary(8 * n_directions)
        hull = ConvexHull(samples)
        logger.warning("%r has no support function: its collision mesh is the hull of surface samples", shape)
        return samples[hull.vertices], float("nan")
    h = np.asarray(h, dtype=float)
    try:
        hs = HalfspaceIntersection(np.column_stack([d, -h]), np.zeros(3))
    except Exception as exc:  # Qhull: the origin is not strictly inside
        raise GeometryError(f"cannot bound {shape!r} by tangent planes (is the body origin inside it?)") from exc
    V = hs.intersections
    V = V[ConvexHull(V).vertices]
    if is_ellipsoid:
        excess = _ellipsoid_excess(V, semi)
    else:
        w = fibonacci_sphere(20000)
        hw = np.asarray(shape.support(w), dtype=float)
        excess = float(max((V @ w.T - hw).max(), 0.0))
    return V, excess


def _groups(rows: np.ndarray) -> dict[tuple[float, ...], np.ndarray]:
    """Indices of identical rows, keyed by the row (first-seen order)."""
    out: dict[tuple[float, ...], list[int]] = {}
    for i, row in enumerate(rows.tolist()):
        out.setdefault(tuple(row), []).append(i)
    return {k: np.array(v) for k, v in out.items()}


class BulletScene3D:
    """A PyBullet client holding one 3D world and one free-flying robot body.

    Attributes:
        client: the physics client id.
        robot_id: the robot's body id (after :meth:`build`).
        obstacle_ids: ``(n + m + 6,)`` body ids: the world's cylinders, its spheres, then the six
            boundary faces (:data:`BOUNDARY_FACES`).
        world: the world built, ``None`` before :meth:`build`.
        robot: the robot shape built.
        robot_mesh_error: how far the robot's collision shape reaches beyond the true body, m
            (0 for a box or polyhedron).
        robot_reach: no point of the collision shape is farther than this from the body origin, m.
    """

    def __init__(self, gui: bool = False):
        """Connect a PyBullet client.

        Args:
            gui: open a PyBullet window (needs a display).

        Raises:
            ConfigError: ``gui`` without a display.
            RuntimeError: PyBullet could not connect.
        """
        self.gui = bool(gui)
        if (
            self.gui
            and sys.platform.startswith("linux")
            and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
        ):
            raise ConfigError("a PyBullet GUI needs a display (DISPLAY is not set)")
        self.client = p.connect(p.GUI if self.gui else p.DIRECT)
        if self.client < 0:
            raise RuntimeError("could not connect to PyBullet")
        if self.gui:
            p.configureDebugVisualizer(p.COV_ENABLE_GUI, 0, physicsClientId=self.client)
        self.robot_id: int | None = None
        self.obstacle_ids: np.ndarray = np.zeros(0, dtype=int)
        self.world: WorldMap3D | None = None
        self.robot: Shape3D | None = None
        self.robot_mesh_error = 0.0
        self.robot_reach = 0.0

    # ------------------------------------------------------------------------------------------
    def _bodies(self, col: int, vis: int, positions: np.ndarray, margin: float | None = None) -> list[int]:
        """Static bodies of one shape at ``positions`` ``(k, 3)`` (one batched call), their ids."""
        c = self.client
        if len(positions) == 1:
            ids = [p.createMultiBody(0, col, vis, basePosition=positions[0].tolist(), physicsClientId=c)]
        else:
            ids = list(p.createMultiBody(0, col, vis, batchPositions=positions.tolist(), physicsClientId=c))
        if margin is not None:
            for body in ids:
                p.changeDynamics(body, -1, collisionMargin=margin, physicsClientId=c)
        return ids

    def build(self, world: WorldMap3D, robot: Shape3D) -> None:
        """Clear the client and create the boundary, the obstacles of ``world`` and the robot.

        Args:
            world: the obstacles.
            robot: the robot body (body frame, origin inside it).

        Raises:
            InputError: ``world`` is not a WorldMap3D or ``robot`` not a 3D shape.
            GeometryError: the robot body cannot be meshed.
        """
        if not isinstance(world, WorldMap3D):
            raise InputError(f"world must be a WorldMap3D, got {type(world).__name__}")
        if not isinstance(robot, Shape3D):
            raise InputError(f"robot must be a 3D shape (sos_safety.Shape3D), got {type(robot).__name__}")
        c, gui = self.client, self.gui
        p.resetSimulation(physicsClientId=c)
        bark, leaf = [0.45, 0.3, 0.2, 1.0], [0.2, 0.55, 0.25, 1.0]
        # One collision shape per distinct size and one batched createMultiBody per shape: PyBullet
        # takes ~0.3 ms per createMultiBody call, and a batch of hundreds costs about one call.
        cyl_ids = np.zeros(len(world.cylinders), dtype=int)
        for key, rows in _groups(world.cylinders[:, 2:5]).items():
            r, z0, z1 = key
            col = p.createCollisionShape(p.GEOM_CYLINDER, radius=r, height=z1 - z0, physicsClientId=c)
            vis = (
                p.createVisualShape(p.GEOM_CYLINDER, radius=r, length=z1 - z0, rgbaColor=bark, physicsClientId=c)
                if gui
                else -1
            )
            pos = np.column_stack([world.cylinders[rows, :2], np.full(len(rows), 0.5 * (z0 + z1))])
            cyl_ids[rows] = self._bodies(col, vis, pos, margin=OBSTACLE_MARGIN)
        sph_ids = np.zeros(len(world.spheres), dtype=int)
        for (r,), rows in _groups(world.spheres[:, 3:4]).items():
            col = p.createCollisionShape(p.GEOM_SPHERE, radius=r, physicsClientId=c)
            vis = p.createVisualShape(p.GEOM_SPHERE, radius=r, rgbaColor=leaf, physicsClientId=c) if gui else -1
            sph_ids[rows] = self._bodies(col, vis, world.spheres[rows, :3])
        ids: list[int] = [*cyl_ids.tolist(), *sph_ids.tolist()]
        lo, hi = world.bounds
        mid = 0.5 * (lo + hi)
        for axis in (2, 0, 1):  # ground, ceiling, then the walls (BOUNDARY_FACES)
            for side, face in ((1.0, lo[axis]), (-1.0, hi[axis])):
                normal = np.zeros(3)
                normal[axis] = side
                position = mid.copy()
                position[axis] = face
                col = p.createCollisionShape(p.GEOM_PLANE, planeNormal=normal.tolist(), physicsClientId=c)
                vis = -1
                if gui and axis == 2 and side > 0:  # show the ground as a thin slab below z_min
                    half = [0.5 * (hi[0] - lo[0]), 0.5 * (hi[1] - lo[1]), 0.01]
                    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, visualFramePosition=[0, 0, -0.01],
                                              rgbaColor=[0.5, 0.45, 0.35, 1], physicsClientId=c)  # fmt: skip
                ids.extend(self._bodies(col, vis, position[None]))
        self.obstacle_ids = np.array(ids, dtype=int)

        if isinstance(robot, Box):
            half = [0.5 * s for s in robot.size]
            col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
            vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=[0.85, 0.2, 0.2, 1],
                                      physicsClientId=c) if gui else -1  # fmt: skip
            self.robot_mesh_error = 0.0
            self.robot_reach = float(np.linalg.norm(half))
        else:
            verts, excess = circumscribed_vertices(robot)
            col = p.createCollisionShape(p.GEOM_MESH, vertices=verts.tolist(), physicsClientId=c)
            vis = p.createVisualShape(p.GEOM_MESH, vertices=verts.tolist(), rgbaColor=[0.85, 0.2, 0.2, 1],
                                      physicsClientId=c) if gui else -1  # fmt: skip
            self.robot_mesh_error = excess
            self.robot_reach = float(np.linalg.norm(verts, axis=1).max())
        self.robot_id = p.createMultiBody(0, col, vis, basePosition=[0.0, 0.0, 0.0], physicsClientId=c)
        p.changeDynamics(self.robot_id, -1, collisionMargin=0.0, physicsClientId=c)
        p.setCollisionFilterGroupMask(self.robot_id, -1, ROBOT_GROUP, 0, physicsClientId=c)
        self.world, self.robot = world, robot
        logger.debug(
            "scene3d: %d cylinders, %d spheres, robot %r (mesh error %.2g m)",
            len(world.cylinders), len(world.spheres), robot, self.robot_mesh_error,
        )  # fmt: skip

    def _require_built(self) -> None:
        if self.robot_id is None or self.world is None:
            raise InputError("BulletScene3D.build(world, robot) must be called first")

    def set_robot_pose(self, pose: Pose3D) -> None:
        """Move the robot body to ``pose`` (world frame).

        Args:
            pose: a :class:`~sos_safety.Pose3D` (or a 4x4 transform).

        Raises:
            InputError: before :meth:`build`, or ``pose`` is not a 3D pose.
        """
        self._require_built()
        pose = Pose3D.coerce(pose)
        p.resetBasePositionAndOrientation(
            self.robot_id, pose.position.tolist(), rotation_to_quaternion(pose.rotation), physicsClientId=self.client
        )

    def obstacle_distances(self, point: np.ndarray) -> np.ndarray:
        """Signed distance from ``point`` to each obstacle, in :attr:`obstacle_ids` order.

        Args:
            point: ``(3,)`` world point.

        Returns:
            ``(n + m + 6,)`` distances (negative inside).
        """
        self._require_built()
        w = self.world
        q = np.asarray(point, dtype=float).reshape(3)
        cyl = point_cylinder_distance(q[None], w.cylinders)[0] if len(w.cylinders) else np.zeros(0)
        sph = np.linalg.norm(w.spheres[:, :3] - q, axis=1) - w.spheres[:, 3]
        lo, hi = w.bounds
        faces = np.array([q[2] - lo[2], hi[2] - q[2], q[0] - lo[0], hi[0] - q[0], q[1] - lo[1], hi[1] - q[1]])
        return np.concatenate([cyl, sph, faces])

    def closest(self, pose: Pose3D) -> tuple[float, int]:
        """The robot's clearance at ``pose`` and the obstacle that sets it.

        The body origin lies inside the body and no point of the collision shape is farther than
        :attr:`robot_reach` from it, so with ``d_k`` the origin's distance to obstacle ``k`` the
        clearance is at most ``min_k d_k`` (where the search starts) and at least
        ``d_k - robot_reach`` to obstacle ``k`` (all obstacles are convex): obstacles are queried
        nearest first with ``p.getClosestPoints`` within the best distance so far, and the search
        stops at the first whose lower bound exceeds it.

        Args:
            pose: the robot's pose (world frame); the body is moved there.

        Returns:
            ``(clearance, k)``: the distance from the robot's collision shape to the nearest
            obstacle or boundary face (negative where they overlap: minus the penetration depth
            Bullet reports), and the index of that obstacle in :attr:`obstacle_ids`
            (:meth:`obstacle_name` names it).

        Raises:
            InputError: before :meth:`build`.
        """
        self.set_robot_pose(pose)
        pose = Pose3D.coerce(pose)
        d = self.obstacle_distances(pose.position)
        order = np.argsort(d)
        best, nearest = float(d[order[0]]), int(order[0])
        reach, c, robot = self.robot_reach, self.client, self.robot_id
        for k in order:
            if d[k] - reach > best:
                break
            for pt in p.getClosestPoints(robot, int(self.obstacle_ids[k]), max(best, 0.0) + 1e-3, physicsClientId=c):
                if pt[8] < best:
                    best, nearest = float(pt[8]), int(k)
        return best, nearest

    def clearance(self, pose: Pose3D) -> float:
        """Distance from the robot at ``pose`` to the nearest obstacle or boundary face (see
        :meth:`closest`; negative when overlapping).

        Args:
            pose: the robot's pose (world frame).

        Returns:
            The clearance, m.
        """
        return self.closest(pose)[0]

    def obstacle_name(self, k: int) -> str:
        """A readable name of obstacle ``k`` (an index into :attr:`obstacle_ids`).

        Args:
            k: the obstacle's index.

        Returns:
            ``"cylinder i"``, ``"sphere j"`` or a boundary face's name.
        """
        self._require_built()
        n, m = len(self.world.cylinders), len(self.world.spheres)
        if k < n:
            return f"cylinder {k}"
        if k < n + m:
            return f"sphere {k - n}"
        return BOUNDARY_FACES[k - n - m]

    def cast_rays(self, origins: np.ndarray, ends: np.ndarray, *, threads: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Cast segments ``origins[i] -> ends[i]`` against the world (never the robot).

        Args:
            origins: ``(N, 3)`` start points (world frame).
            ends: ``(N, 3)`` end points.
            threads: ``numThreads`` of ``p.rayTestBatch`` (1: this thread; 0: all cores).

        Returns:
            ``(fractions (N,), hit (N,) bool)``: the fraction of each segment at its first
            return (1 without one) and whether it returned; see the module docs for Bullet's
            1 mm ray tolerance.

        Raises:
            InputError: bad array shapes, or before :meth:`build`.
        """
        self._require_built()
        O = np.asarray(origins, dtype=float)
        E = np.asarray(ends, dtype=float)
        if O.ndim != 2 or O.shape[1] != 3 or E.shape != O.shape:
            raise InputError(f"origins and ends must both have shape (N, 3), got {O.shape} and {E.shape}")
        n = len(O)
        fractions, hit = np.ones(n), np.zeros(n, dtype=bool)
        # PyBullet refuses more than MAX_RAY_INTERSECTION_BATCH_SIZE rays and returns nothing,
        # silently, for exactly that many (measured, PyBullet 3.2.7): one fewer per batch
        step = int(p.MAX_RAY_INTERSECTION_BATCH_SIZE) - 1
        for s in range(0, n, step):
            res = p.rayTestBatch(
                O[s : s + step],  # numpy rows are read as sequences (faster than .tolist())
                E[s : s + step],
                numThreads=threads,
                collisionFilterMask=RAY_MASK,
                physicsClientId=self.client,
            )
            k = len(res)
            if k != min(step, n - s):
                raise RuntimeError(f"p.rayTestBatch returned {k} results for {min(step, n - s)} rays")
            uid = np.fromiter((r[0] for r in res), dtype=np.int64, count=k)
            frac = np.fromiter((r[2] for r in res), dtype=float, count=k)
            h = uid >= 0
            hit[s : s + k] = h
            fractions[s : s + k] = np.where(h, frac, 1.0)
        return fractions, hit

    def close(self) -> None:
        """Disconnect the client (idempotent)."""
        if self.client is not None and self.client >= 0:
            try:
                p.disconnect(physicsClientId=self.client)
            except p.error:  # already disconnected (e.g. the GUI window was closed)
                pass
            self.client = -1
