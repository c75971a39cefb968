"""Independent geometric containment check of a robot pose (or motion) in a free region.

This module does not use the SOS machinery: it answers "is ``R x + p`` in ``{A z <= b}`` for
every ``x`` of the robot?" by plain geometry, so that every command the controller emits is
checked by code that shares nothing with the code that chose it.

* :class:`~sos_safety.Polygon`: the transformed vertices (exact).
* :class:`~sos_safety.Ellipse`: the support function ``sqrt(a^2 d_1^2 + b^2 d_2^2)`` (exact).
* general :class:`~sos_safety.SemialgebraicSet`: 2048 boundary samples; the reported margin
  is the sampled one minus the largest gap between consecutive samples (``resolution``).

``margin`` is the smallest distance from the robot to a face, in metres (the region's rows are
unit); ``contained`` is ``margin >= 0``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .geometry import Ellipse, Polygon, Polytope, Pose2D, SemialgebraicSet, Shape
from .kinematics import se2_exp

IDENTITY = Pose2D(0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Certificate:
    """Result of :func:`certify`."""

    contained: bool
    margin: float  # min over faces of b_i - max_{x in A} a_i^T (R x + p), minus `resolution`
    face: int  # the face attaining the margin
    method: str  # "vertices", "support_function" or "boundary_sampling"
    resolution: float = 0.0  # sampling error already subtracted from `margin`

    def __bool__(self) -> bool:
        return self.contained


def sampling_resolution(robot: Shape) -> float:
    """The error term :func:`certify` subtracts for ``robot`` (0 for exact checks)."""
    if isinstance(robot, Polygon | Ellipse):
        return 0.0
    pts = _samples(robot)
    return float(np.linalg.norm(np.roll(pts, -1, axis=0) - pts, axis=1).max())


def _samples(robot: Shape) -> np.ndarray:
    if isinstance(robot, SemialgebraicSet):
        return robot._boundary_samples
    return robot.boundary(2048)


def face_slacks(robot: Shape, region: Polytope, pose: Pose2D) -> tuple[np.ndarray, str, float]:
    """``b_i - max_{x in A} a_i^T (R x + p)`` per face, the method used and its resolution."""
    R, p = pose.rotation, pose.translation
    if isinstance(robot, Polygon):
        Z = robot.vertices @ R.T + p
        return (region.b[:, None] - region.A @ Z.T).min(axis=1), "vertices", 0.0
    if isinstance(robot, Ellipse):
        a, b = robot.semi_axes
        D = region.A @ R  # rows: (R^T a_i)^T
        h = np.sqrt((a * D[:, 0]) ** 2 + (b * D[:, 1]) ** 2)
        return region.b - region.A @ p - h, "support_function", 0.0
    Z = _samples(robot) @ R.T + p
    res = sampling_resolution(robot)
    return (region.b[:, None] - region.A @ Z.T).min(axis=1) - res, "boundary_sampling", res


def certify(robot: Shape, region: Polytope, pose: Pose2D = IDENTITY) -> Certificate:
    """Check that ``robot`` placed at ``pose`` (in the region's frame) lies inside ``region``."""
    slack, method, res = face_slacks(robot, region, pose)
    i = int(np.argmin(slack))
    margin = float(slack[i])
    return Certificate(margin >= 0.0, margin, i, method, res)


def sweep_margin(robot: Shape, v_hat_norm: float, theta: float, substeps: int) -> float:
    """Clearance that each sub-step pose needs so that the arcs between them stay inside.

    During a rotating screw motion every robot point moves on a circle about the rotation
    centre ``c`` (``|c| = |v_hat|``), at distance at most ``r = radius + |v_hat|``. The slack
    ``s(phi) = b_i - a_i^T q(phi)`` of a face then has ``|s''| <= r``, so on a sub-step of angle
    ``Delta`` the interpolation error bound gives ``s(phi) >= phi (s_1 / Delta - r Delta / 2)``
    whenever ``s >= 0`` at the start: ``s_1 >= r Delta^2 / 2`` at each sub-step end suffices.
    Pure translations need nothing (segments in a convex region).
    """
    delta = theta / substeps
    return 0.5 * (robot.radius + v_hat_norm) * delta * delta


def certify_screw_motion(
    robot: Shape,
    region: Polytope,
    w: int,
    v_hat: np.ndarray,
    theta: float,
    substeps: int | None = None,
) -> Certificate:
    """Certify the pose after the screw step, or with ``substeps`` the whole motion t..t+dt.

    With ``substeps``, the poses at ``k theta / substeps`` must clear :func:`sweep_margin` for a
    rotating screw; the returned margin is the worst ``slack - required`` over sub-steps.
    """
    # The screw step is the twist (v_hat, w) held for the time theta: one code path for both.
    v_hat = np.asarray(v_hat, dtype=float)
    return certify_twist(robot, region, (v_hat[0], v_hat[1], w), theta, substeps)


def certify_twist(
    robot: Shape,
    region: Polytope,
    twist: np.ndarray,
    dt: float,
    substeps: int | None = None,
) -> Certificate:
    """Certify the pose reached by holding any body twist ``(v_x, v_y, omega_z)`` for ``dt``.

    The general counterpart of :func:`certify_screw_motion` for twists outside the screw set
    (any yaw rate, not only ``0`` or ``+-omega_max``). With ``substeps``, the whole motion is
    certified: a rotating twist moves every point on an arc about the instantaneous centre
    ``c`` with ``|c| = |v| / |omega_z|`` through the angle ``|omega_z| dt``, so the sub-step
    poses must clear :func:`sweep_margin` for that centre and angle. The start pose is not
    checked here (callers check it once per step).
    """
    vx, vy, wz = (float(t) for t in twist)
    if substeps is None or wz == 0.0:
        return certify(robot, region, se2_exp((vx, vy, wz), dt))
    # sweep_margin(robot, |v| / |wz|, |wz| dt, n), multiplied out: no division, so a tiny
    # (even subnormal) yaw rate gives the translation's bound, not inf * 0.
    step = dt / substeps
    need = 0.5 * (robot.radius * (wz * step) ** 2 + math.hypot(vx, vy) * abs(wz) * step * step)
    worst: Certificate | None = None
    for k in range(1, substeps + 1):
        c = certify(robot, region, se2_exp((vx, vy, wz), dt * k / substeps))
        if worst is None or c.margin - need < worst.margin:
            worst = Certificate(c.margin - need >= 0.0, c.margin - need, c.face, c.method, c.resolution)
    assert worst is not None
    return worst
