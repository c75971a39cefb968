"""The A1's collision geometry as points, for measuring where its body reaches.

:class:`BodyGeometry` reads every link's collision shapes from PyBullet
(``p.getCollisionShapeData``; the convex meshes Bullet builds from the URDF's cylinders through
``p.getMeshData``) and keeps, per shape, points in the link's inertial (centre-of-mass) frame,
the frame both calls use, such that the shape is exactly the convex hull of those points, each
grown by its point's ``radius``:

* box: its 8 corners (radius 0);
* convex mesh: its vertices (radius 0); Bullet collides with this hull, not the URDF cylinder;
* sphere: its centre, radius the sphere's;
* capsule: the two end centres of its segment, radius the capsule's;
* cylinder (an implicit one, ``URDF_USE_IMPLICIT_CYLINDER``): ``CYLINDER_SIDES`` vertices per
  rim of the regular polygon *circumscribed* about each rim circle (radius 0), a hull that
  contains the cylinder.

Any convex function of position (a signed distance to a convex set, a coordinate) then takes
its maximum over a shape at one of these points, plus the radius where the function is
1-Lipschitz: the measurements built on it (:func:`rectangle_excess`) are exact for boxes,
meshes, spheres and capsules and conservative for implicit cylinders. Bullet's own collision
margin on convex meshes (about 1 mm) is not part of the geometry here.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pybullet as p

from .robot import quat_to_matrix

#: Link groups of the A1 reported by the footprint measurements, in report order.
LINK_GROUPS: tuple[str, ...] = ("trunk", "hips", "thighs", "calves", "feet")
#: Sides of the polygon circumscribed about an implicit cylinder's rims.
CYLINDER_SIDES = 32


def link_group(name: str) -> str:
    """The :data:`LINK_GROUPS` entry of an A1 link name (``FR_upper`` -> ``thighs``)."""
    if name.endswith("_toe"):
        return "feet"
    if name.endswith("_lower"):
        return "calves"
    if name.endswith("_upper"):
        return "thighs"
    if name.endswith("_hip") or name.endswith("_upper_shoulder"):
        return "hips"
    return "trunk"  # the trunk itself and the imu link fixed inside it


def link_names(client: int, body: int) -> dict[int, str]:
    """Link index -> name for every link of ``body``, ``-1`` the base."""
    names = {-1: p.getBodyInfo(body, physicsClientId=client)[0].decode()}
    for j in range(p.getNumJoints(body, physicsClientId=client)):
        names[j] = p.getJointInfo(body, j, physicsClientId=client)[12].decode()
    return names


def _shape_points(client: int, body: int, link: int, index: int, shape: tuple) -> tuple[np.ndarray, float]:
    """Points (in the link's inertial frame) and radius of one collision shape (module docs)."""
    geom, dims = shape[2], shape[3]
    R, t = quat_to_matrix(shape[6]), np.asarray(shape[5], dtype=float)
    if geom == p.GEOM_BOX:
        h = 0.5 * np.asarray(dims, dtype=float)
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float) * h
        return corners @ R.T + t, 0.0
    if geom == p.GEOM_SPHERE:
        return t[None, :], float(dims[0])
    if geom == p.GEOM_CAPSULE:
        half, radius = 0.5 * float(dims[0]), float(dims[1])
        return np.array([[0.0, 0.0, -half], [0.0, 0.0, half]]) @ R.T + t, radius
    if geom == p.GEOM_CYLINDER:
        half, radius = 0.5 * float(dims[0]), float(dims[1])
        phi = np.arange(CYLINDER_SIDES) * (2.0 * np.pi / CYLINDER_SIDES)
        rim = radius / np.cos(np.pi / CYLINDER_SIDES) * np.stack([np.cos(phi), np.sin(phi)], axis=1)
        pts = np.concatenate([np.column_stack([rim, np.full(len(rim), z)]) for z in (-half, half)])
        return pts @ R.T + t, 0.0
    if geom == p.GEOM_MESH:
        # getMeshData returns the convex hull Bullet collides with, already in the link's
        # inertial frame (the shape's local frame applied).
        _, vertices = p.getMeshData(body, link, collisionShapeIndex=index, physicsClientId=client)
        return np.asarray(vertices, dtype=float).reshape(-1, 3), 0.0
    raise ValueError(f"link {link} of body {body} has a collision shape of unsupported type {geom}")


@dataclasses.dataclass(frozen=True)
class BodyGeometry:
    """Every collision shape of a body as points grown by a radius (module docs).

    Attributes:
        body: PyBullet body id; ``client`` its physics client.
        links: link indices, ``-1`` the base, one per link that has collision geometry.
        names: their link names; ``groups`` their :func:`link_group`.
        points: ``(N, 3)`` points in their link's inertial frame.
        radii: ``(N,)`` the radius each point is grown by (spheres, capsules; else 0).
        owner: ``(N,)`` index into ``links`` of each point's link.
    """

    client: int
    body: int
    links: tuple[int, ...]
    names: tuple[str, ...]
    groups: tuple[str, ...]
    points: np.ndarray
    radii: np.ndarray
    owner: np.ndarray

    @classmethod
    def of(cls, client: int, body: int) -> BodyGeometry:
        """Read the collision geometry of every link of ``body``."""
        names = link_names(client, body)
        links, pts, radii, owner = [], [], [], []
        for link in sorted(names):
            shapes = p.getCollisionShapeData(body, link, physicsClientId=client)
            if not shapes:
                continue
            k = len(links)
            links.append(link)
            for index, shape in enumerate(shapes):
                q, r = _shape_points(client, body, link, index, shape)
                pts.append(q)
                radii.append(np.full(len(q), r))
                owner.append(np.full(len(q), k))
        return cls(
            client=client,
            body=body,
            links=tuple(links),
            names=tuple(names[k] for k in links),
            groups=tuple(link_group(names[k]) for k in links),
            points=np.concatenate(pts),
            radii=np.concatenate(radii),
            owner=np.concatenate(owner),
        )

    def link_frames(self) -> tuple[np.ndarray, np.ndarray]:
        """World position ``(L, 3)`` and rotation ``(L, 3, 3)`` of each link's inertial frame now."""
        c = self.client
        pos, rot = [], []
        children = [k for k in self.links if k >= 0]
        # computeForwardKinematics: without it PyBullet returns the link poses of the previous step.
        states = p.getLinkStates(self.body, children, computeForwardKinematics=1, physicsClientId=c)
        states = dict(zip(children, states, strict=True))
        for k in self.links:
            if k < 0:
                x, q = p.getBasePositionAndOrientation(self.body, physicsClientId=c)
            else:
                x, q = states[k][0], states[k][1]  # centre-of-mass frame, as getCollisionShapeData
            pos.append(x)
            rot.append(quat_to_matrix(q))
        return np.asarray(pos, dtype=float), np.asarray(rot)

    def world_points(self) -> np.ndarray:
        """``(N, 3)`` the :attr:`points` in the world frame, the body as it stands now."""
        pos, rot = self.link_frames()
        return np.einsum("nij,nj->ni", rot[self.owner], self.points) + pos[self.owner]

    def group_mask(self, group: str) -> np.ndarray:
        """``(N,)`` the points of the links of ``group``."""
        return np.array([self.groups[k] == group for k in self.owner], dtype=bool)


def planar_points(points_world: np.ndarray, x: float, y: float, yaw: float) -> np.ndarray:
    """``(N, 2)`` world points projected to the floor and expressed in the planar frame at
    ``(x, y, yaw)`` (x forward, y left)."""
    c, s = np.cos(yaw), np.sin(yaw)
    dx, dy = points_world[:, 0] - x, points_world[:, 1] - y
    return np.column_stack([c * dx + s * dy, -s * dx + c * dy])


def rectangle_excess(points_xy: np.ndarray, radii: np.ndarray, half_length: float, half_width: float) -> np.ndarray:
    """``(N,)`` how far each disk (centre ``points_xy``, radius ``radii``) reaches outside the
    centred rectangle ``[-half_length, half_length] x [-half_width, half_width]``: the largest
    signed distance to the rectangle over the disk (negative: the disk is inside with that
    margin). Exact: the signed distance is 1-Lipschitz and grows at rate 1 along its gradient,
    so its maximum over a disk is its value at the centre plus the radius."""
    qx = np.abs(points_xy[:, 0]) - half_length
    qy = np.abs(points_xy[:, 1]) - half_width
    outside = np.hypot(np.maximum(qx, 0.0), np.maximum(qy, 0.0))
    inside = np.minimum(np.maximum(qx, qy), 0.0)
    return outside + inside + radii


def planar_extent(points_xy: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """``(4,)`` how far the disks reach forward, backward, left and right: ``max x``, ``max -x``,
    ``max y``, ``max -y`` over the disks."""
    r = radii
    return np.array(
        [
            (points_xy[:, 0] + r).max(),
            (r - points_xy[:, 0]).max(),
            (points_xy[:, 1] + r).max(),
            (r - points_xy[:, 1]).max(),
        ]
    )


def reach_bound(geometry: BodyGeometry) -> float:
    """An upper bound, for every joint configuration, on the distance from the base link's
    (URDF) origin to any point of the body's collision geometry.

    Along the kinematic chain every offset is rigid: base origin to its centre of mass, a
    parent's centre of mass to the joint frame (``getJointInfo``'s parent frame position, given
    in the parent's inertial frame), the joint frame to the child's centre of mass (its local
    inertial offset), and the centre of mass to each geometry point (plus its radius). Revolute
    and fixed joints only rotate these vectors, so by the triangle inequality the sum of their
    lengths bounds the distance; the base's tilt changes nothing.
    """
    c, body = geometry.client, geometry.body
    com = {-1: float(np.linalg.norm(p.getDynamicsInfo(body, -1, physicsClientId=c)[3]))}
    n = p.getNumJoints(body, physicsClientId=c)
    for j in range(n):  # URDF link indices are in parent-before-child order
        info = p.getJointInfo(body, j, physicsClientId=c)
        if info[2] not in (p.JOINT_REVOLUTE, p.JOINT_FIXED):
            raise ValueError(f"joint {info[1].decode()} is not revolute or fixed: no rigid chain bound")
        inertial = p.getLinkState(body, j, physicsClientId=c)[2]
        com[j] = com[int(info[16])] + float(np.linalg.norm(info[14])) + float(np.linalg.norm(inertial))
    owner_com = np.array([com[k] for k in geometry.links])[geometry.owner]
    return float((owner_com + np.linalg.norm(geometry.points, axis=1) + geometry.radii).max())
