"""Independent geometric containment check of a robot pose (or motion) in a free region.

This module does not use the SOS machinery: it answers "is ``R x + p`` in ``{A z <= b}`` for
every ``x`` of the robot?" by plain geometry, so that every command the controller emits is
checked by code that shares nothing with the code that chose it.

* :class:`~sos_safety.Polygon`: the transformed vertices (exact).
* :class:`~sos_safety.Ellipse`: the support function ``sqrt(a^2 d_1^2 + b^2 d_2^2)`` (exact).
* general :class:`~sos_safety.SemialgebraicSet`: 2048 boundary samples; the reported margin
  is the sampled one minus the largest gap between consecutive samples (``resolution``).
* in 3D, :class:`~sos_safety.Polyhedron` and :class:`~sos_safety.Box` by their vertices and
  :class:`~sos_safety.Ellipsoid` and :class:`~sos_safety.EllipticCylinder` by their support
  functions (all exact); a general
  :class:`~sos_safety.SemialgebraicSet3D` by 8192 surface samples, minus their covering radius
  measured against 4x denser probes (times 1.5), because ``a^T x`` is 1-Lipschitz.

The robot, the region and the pose must all be planar or all 3D.

``margin`` is the smallest distance from the robot to a face, in metres (the region's rows are
unit); ``contained`` is ``margin >= 0``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from .exceptions import GeometryError, InputError
from .geometry import Ellipse, Polygon, Polytope, Pose2D, Shape
from .geometry3d import Ellipsoid, EllipticCylinder, Polyhedron, Pose3D
from .kinematics import se2_exp
from .kinematics3d import se3_exp
from .qp2d import RO1, RO2, RO3, W2, _njit  # the compile helper and array types only

IDENTITY = Pose2D(0.0, 0.0, 0.0)
IDENTITY_3D = Pose3D()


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
    if isinstance(robot, Polygon | Ellipse | Polyhedron | Ellipsoid | EllipticCylinder):
        return 0.0
    cached = robot.__dict__.get("_sampling_resolution")
    if cached is None:
        pts = _samples(robot)
        if robot.dim == 2:
            cached = float(np.linalg.norm(np.roll(pts, -1, axis=0) - pts, axis=1).max())
        else:
            from scipy.spatial import cKDTree

            gap, _ = cKDTree(pts).query(robot.boundary(4 * pts.shape[0]))
            cached = 1.5 * float(gap.max())
        robot.__dict__["_sampling_resolution"] = cached
    return cached


def _samples(robot: Shape) -> np.ndarray:
    if hasattr(robot, "_boundary_samples"):
        return robot._boundary_samples
    return robot.boundary(2048)


def face_slacks(robot: Shape, region: Polytope, pose: Pose2D | Pose3D) -> tuple[np.ndarray, str, float]:
    """``b_i - max_{x in A} a_i^T (R x + p)`` per face, the method used and its resolution."""
    R, p = pose.rotation, pose.translation
    if isinstance(robot, Polygon | Polyhedron):
        Z = robot.vertices @ R.T + p
        return (region.b[:, None] - region.A @ Z.T).min(axis=1), "vertices", 0.0
    if isinstance(robot, Ellipse | Ellipsoid):
        D = region.A @ R  # rows: (R^T a_i)^T
        h = np.sqrt(((D * np.asarray(robot.semi_axes)) ** 2).sum(axis=1))
        return region.b - region.A @ p - h, "support_function", 0.0
    if isinstance(robot, EllipticCylinder):
        return region.b - region.A @ p - robot.support(region.A @ R), "support_function", 0.0
    Z = _samples(robot) @ R.T + p
    res = sampling_resolution(robot)
    return (region.b[:, None] - region.A @ Z.T).min(axis=1) - res, "boundary_sampling", res


def check_dimensions(robot: Shape, region: Polytope, pose: object | None = None) -> None:
    """Raise a clear error when planar and 3D objects are mixed."""
    if not isinstance(robot, Shape):
        raise GeometryError(f"robot must be a sos_safety shape, got {type(robot).__name__}")
    if not isinstance(region, Polytope):
        raise InputError(f"region must be a sos_safety.Polytope, got {type(region).__name__}")
    if region.dim != robot.dim:
        raise InputError(f"the robot is {robot.dim}D but the region is {region.dim}D (A has {region.dim} columns)")
    if pose is not None and isinstance(pose, Pose2D) != (robot.dim == 2):
        raise InputError(f"the robot is {robot.dim}D but the pose is a {type(pose).__name__}")


def certify(robot: Shape, region: Polytope, pose: Pose2D | Pose3D | None = None) -> Certificate:
    """Check that ``robot`` placed at ``pose`` (in the region's frame; default the identity)
    lies inside ``region``."""
    check_dimensions(robot, region, pose)
    if pose is None:
        pose = IDENTITY if robot.dim == 2 else IDENTITY_3D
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
    """Certify the pose reached by holding any body twist for ``dt``: planar
    ``(v_x, v_y, omega_z)`` or, for a 3D robot, ``(omega_x, omega_y, omega_z, v_x, v_y, v_z)``.

    The general counterpart of :func:`certify_screw_motion` for twists outside the screw set
    (any rotation rate, not only ``0`` or ``omega_max``). With ``substeps``, the whole motion is
    certified: with the twist held, a body point ``x`` moves with acceleration
    ``omega x (omega x x + v)`` (in the body frame at the start), of norm at most
    ``|omega| (|omega| r + |v|)`` (``r`` the robot's radius), in the plane and in space alike.
    A face's slack ``s(t)`` then has ``|s''|`` below that bound, and when ``s >= 0`` at the start
    of a sub-step of length ``h``, ``s >= |omega| (|omega| r + |v|) h^2 / 2`` at its end keeps it
    nonnegative throughout (interpolation error bound; :func:`sweep_margin` is the same bound in
    screw units). A translation needs nothing (segments in a convex region). The start pose is
    not checked here (callers check it once per step).
    """
    tw = np.asarray(twist, dtype=float).reshape(-1)
    if robot.dim == 3:
        if tw.shape != (6,):
            raise InputError(f"a 3D robot's twist has six entries (omega, v), got shape {tw.shape}")
        w_norm, v_norm = float(np.linalg.norm(tw[:3])), float(np.linalg.norm(tw[3:]))

        def pose_at(t: float):
            return se3_exp(tw, t)
    else:
        if tw.shape != (3,):
            raise InputError(f"a planar robot's twist has three entries (v_x, v_y, omega_z), got shape {tw.shape}")
        w_norm, v_norm = abs(float(tw[2])), math.hypot(float(tw[0]), float(tw[1]))

        def pose_at(t: float):
            return se2_exp(tw, t)

    if substeps is None or w_norm == 0.0:
        return certify(robot, region, pose_at(dt))
    # Multiplied out, no division: a tiny (even subnormal) rate gives the translation's bound.
    step = dt / substeps
    need = 0.5 * (robot.radius * (w_norm * step) ** 2 + v_norm * w_norm * step * step)
    worst: Certificate | None = None
    for k in range(1, substeps + 1):
        c = certify(robot, region, pose_at(dt * k / substeps))
        if worst is None or c.margin - need < worst.margin:
            worst = Certificate(c.margin - need >= 0.0, c.margin - need, c.face, c.method, c.resolution)
    assert worst is not None
    return worst


# --------------------------------------------------------------------------------------------
# Batched planar checks (the controller's fast path and its batched solve)
# --------------------------------------------------------------------------------------------
def planar_slacks(robot: Shape, A: np.ndarray, b: np.ndarray, R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """``b_i - max_{x in A} a_i^T (R x + p)`` for a batch of planar regions and poses.

    ``A (N, m, 2)`` (unit rows; a region padded by repeating a row is fine), ``b (N, m)``, and
    ``n`` poses per region: ``R (N, n, 2, 2)``, ``p (N, n, 2)``. Returns ``(N, n, m)``, by the same
    geometry as :func:`face_slacks` (vertices, closed-form support function, or boundary samples
    minus :func:`sampling_resolution`), not by the SOS bounds of the controller.
    """
    Ab = A[:, None]  # (N, 1, m, 2)
    bb = b[:, None, :]
    if isinstance(robot, Polygon) or not isinstance(robot, Ellipse):
        pts = robot.vertices if isinstance(robot, Polygon) else _samples(robot)
        Z = pts @ R.transpose(0, 1, 3, 2) + p[:, :, None, :]  # (N, n, k, 2)
        slack = (bb[..., None] - Ab @ Z.transpose(0, 1, 3, 2)).min(axis=3)
        return slack if isinstance(robot, Polygon) else slack - sampling_resolution(robot)
    D = Ab @ R  # rows (R^T a_i)^T
    h = np.sqrt(((D * np.asarray(robot.semi_axes)) ** 2).sum(axis=3))
    return bb - (Ab @ p[..., None])[..., 0] - h


def se2_exp_batch(v: np.ndarray, wz: np.ndarray, dt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`sos_safety.kinematics.se2_exp` for the twists ``(v_x, v_y, omega_z)`` held for the
    times ``dt``, broadcast: ``v (..., 2)``, ``wz (...)``, ``dt (...)``; returns ``R (..., 2, 2)``
    and ``p (..., 2)``."""
    phi = wz * dt
    small = np.abs(phi) < 1e-9
    sin, cos = np.sin(phi), np.cos(phi)
    if small.any():
        safe = np.where(small, 1.0, phi)
        # Second-order series of sin(phi)/phi and (1 - cos(phi))/phi near 0.
        a = np.where(small, 1.0 - phi * phi / 6.0, sin / safe)
        c = np.where(small, phi / 2.0, 2.0 * np.sin(0.5 * phi) ** 2 / safe)
    else:
        a, c = sin / phi, 2.0 * np.sin(0.5 * phi) ** 2 / phi  # 2 sin^2(phi / 2) = 1 - cos(phi)
    vx, vy = v[..., 0], v[..., 1]
    p = np.empty(np.broadcast(vx, phi).shape + (2,))
    p[..., 0] = (a * vx - c * vy) * dt
    p[..., 1] = (c * vx + a * vy) * dt
    R = np.empty(phi.shape + (2, 2))
    R[..., 0, 0] = R[..., 1, 1] = cos
    R[..., 0, 1] = -sin
    R[..., 1, 0] = sin
    return R, p


def certify_screw_motions(
    robot: Shape,
    A: np.ndarray,
    b: np.ndarray,
    w: np.ndarray,
    v_hat: np.ndarray,
    theta: float,
    substeps: int | None = None,
    backend: str = "numba",
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`certify_screw_motion` for ``N`` planar regions and commands at once.

    ``A (N, m, 2)``, ``b (N, m)`` (unit rows, padded by repeating a row where regions have fewer
    faces), ``w (N,)``, ``v_hat (N, 2)``. Returns the margins ``(N,)`` and faces ``(N,)`` that
    :func:`certify_screw_motion` returns for each (the twist ``(v_hat, w)`` held for ``theta``,
    :func:`certify_twists`; ``backend`` as there).
    """
    v = np.asarray(v_hat, dtype=float)
    twists = np.concatenate([v, np.asarray(w, dtype=float)[:, None]], axis=1)
    return certify_twists(robot, A, b, twists, theta, substeps, backend)


def certify_twists(
    robot: Shape,
    A: np.ndarray,
    b: np.ndarray,
    twists: np.ndarray,
    dt: float,
    substeps: int | None = None,
    backend: str = "numba",
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`certify_twist` for ``N`` planar regions and twists ``(N, 3)`` at once.

    Computed the same way: the pose of each twist by the SE(2) exponential (not the controller's
    screw matrices), the robot's exact geometry (:func:`planar_slacks`), and with ``substeps``
    the sub-step poses of a rotating twist minus the arc bound of :func:`certify_twist`; a
    translation is certified by its end pose. Returns the margins ``(N,)`` and faces ``(N,)``.

    ``backend="numba"`` (default): one compiled pass (:func:`_twists_kernel`, the same formulas
    one scenario at a time); ``"numpy"``: the vectorized reference.
    """
    if backend not in ("numba", "numpy"):
        raise ValueError(f'backend must be "numba" or "numpy", got {backend!r}')
    twists = np.asarray(twists, dtype=float)
    if backend == "numba":
        N = twists.shape[0]
        out = np.empty((N, 2))
        _twists_kernel(
            check_table(robot),
            np.ascontiguousarray(A, dtype=np.float64),
            np.ascontiguousarray(b, dtype=np.float64),
            np.ascontiguousarray(twists, dtype=np.float64),
            float(dt),
            0 if substeps is None else int(substeps),
            out,
        )
        return out[:, 0].copy(), out[:, 1].astype(np.int64)
    v, wz = twists[:, :2], twists[:, 2]
    n = 1 if substeps is None else int(substeps)
    k = np.arange(1, n + 1)
    R, p = se2_exp_batch(v[:, None, :], wz[:, None], dt * k / n)
    slacks = planar_slacks(robot, A, b, R, p)  # (N, n, m)
    face = slacks.argmin(axis=2)
    slack = slacks.min(axis=2)  # (N, n)
    if substeps is not None:
        step = dt / n
        need = 0.5 * (robot.radius * (wz * step) ** 2 + np.hypot(v[:, 0], v[:, 1]) * np.abs(wz) * step * step)
        slack = slack - need[:, None]
        slack[wz == 0.0, :-1] = np.inf  # a translation: its end pose alone, as certify_twist does
    i = slack.argmin(axis=1)
    rows = np.arange(slack.shape[0])
    return slack[rows, i], face[rows, i]


def planar_method(robot: Shape) -> tuple[str, float]:
    """The :attr:`Certificate.method` and ``resolution`` of the checks of a planar robot."""
    if isinstance(robot, Polygon):
        return "vertices", 0.0
    if isinstance(robot, Ellipse):
        return "support_function", 0.0
    return "boundary_sampling", sampling_resolution(robot)


# --------------------------------------------------------------------------------------------
# Compiled planar checks: the same geometry as the numpy code above, one scenario at a time.
#
# These kernels are the independent check of the controller's compiled fast path: they read only
# the robot's own geometry (check_table: its vertices, its semi-axes or its boundary samples) and
# compute each pose by the SE(2) exponential, never the solver's support tables, screw matrices
# or rows. Results equal the numpy functions above to rounding (tested on random inputs).
# --------------------------------------------------------------------------------------------
#: check_table kinds
_POINTS, _ELLIPSE = 0.0, 1.0


def check_table(robot: Shape) -> np.ndarray:
    """The planar robot's geometry for the compiled checks, one read-only float64 array:
    ``[kind, resolution, radius, n, data...]``; kind 0: ``n`` points ``(x, y)`` (a polygon's
    vertices, or a general set's boundary samples with their ``resolution``), kind 1: an
    ellipse's two semi-axes. Built once per robot and kept on it."""
    cached = robot.__dict__.get("_check_table")
    if cached is None:
        if robot.dim != 2:
            raise InputError(f"check_table is for planar robots, got a {robot.dim}D robot")
        if isinstance(robot, Ellipse):
            head, data = [_ELLIPSE, 0.0, float(robot.radius), 0.0], np.asarray(robot.semi_axes, dtype=float)
        else:
            pts = robot.vertices if isinstance(robot, Polygon) else _samples(robot)
            res = 0.0 if isinstance(robot, Polygon) else sampling_resolution(robot)
            head, data = [_POINTS, res, float(robot.radius), float(len(pts))], np.asarray(pts, dtype=float)
        cached = np.ascontiguousarray(np.concatenate([head, data.reshape(-1)]), dtype=np.float64)
        cached.setflags(write=False)
        robot.__dict__["_check_table"] = cached
    return cached


@_njit()
def _n_faces(A: np.ndarray, b: np.ndarray) -> int:
    """The rows of ``A (m, 2)``, ``b (m,)`` without trailing exact repeats of a row (the padding of
    stacked regions): a repeated face changes no slack minimum, and its first copy comes first."""
    m = b.shape[0]
    while m > 1 and A[m - 1, 0] == A[m - 2, 0] and A[m - 1, 1] == A[m - 2, 1] and b[m - 1] == b[m - 2]:
        m -= 1
    return m


@_njit()
def _face_slacks_min(
    C: np.ndarray, A: np.ndarray, b: np.ndarray, nf: int, c: float, s: float, px: float, py: float
) -> tuple[float, int]:
    """``min_i b_i - max_{x in robot} a_i^T (R x + p)`` over the first ``nf`` faces and the first
    face attaining it (NaN, and its face, if any slack is NaN: np.min / np.argmin), for the pose
    ``R = [[c, -s], [s, c]]``, ``p = (px, py)``: :func:`face_slacks` / :func:`planar_slacks`."""
    margin = np.inf
    face = 0
    res = C[1]
    for i in range(nf):
        a0, a1 = A[i, 0], A[i, 1]
        if C[0] == _ELLIPSE:
            d0 = a0 * c + a1 * s  # (A R)_i: R^T a_i
            d1 = a0 * -s + a1 * c
            e0, e1 = d0 * C[4], d1 * C[5]
            sl = (b[i] - (a0 * px + a1 * py)) - np.sqrt(e0 * e0 + e1 * e1)
        else:
            mn = np.inf
            for j in range(int(C[3])):
                x0, x1 = C[4 + 2 * j], C[5 + 2 * j]
                z0 = (x0 * c + x1 * -s) + px  # R x + p
                z1 = (x0 * s + x1 * c) + py
                v = b[i] - (a0 * z0 + a1 * z1)
                if not (v >= mn):
                    mn = v
                    if v != v:
                        break
            sl = mn - res
        if not (sl >= margin):
            margin, face = sl, i
            if sl != sl:
                break
    return margin, face


@_njit()
def _se2_pose(vx: float, vy: float, wz: float, dt: float) -> tuple[float, float, float, float]:
    """``(x, y, cos yaw, sin yaw)`` of :func:`sos_safety.kinematics.se2_exp` (same formulas)."""
    phi = wz * dt
    if abs(phi) < 1e-9:
        a, bb = 1.0 - phi * phi / 6.0, phi / 2.0
    else:
        sh = np.sin(0.5 * phi)
        a, bb = np.sin(phi) / phi, 2.0 * (sh * sh) / phi
    return (a * vx - bb * vy) * dt, (bb * vx + a * vy) * dt, np.cos(phi), np.sin(phi)


@_njit()
def _twist_margin(
    C: np.ndarray, A: np.ndarray, b: np.ndarray, nf: int, vx: float, vy: float, wz: float, dt: float, substeps: int
) -> tuple[float, int]:
    """:func:`certify_twist` of the twist ``(vx, vy, wz)`` held for ``dt`` (``substeps`` 0: None):
    its margin and face. A screw step ``(w, v_hat)`` is the twist ``(v_hat, w)`` held for
    ``theta`` (:func:`certify_screw_motion`)."""
    if substeps <= 0 or wz == 0.0:
        x, y, c, s = _se2_pose(vx, vy, wz, dt)
        return _face_slacks_min(C, A, b, nf, c, s, x, y)
    step = dt / substeps
    w_norm = abs(wz)
    need = 0.5 * (C[2] * (w_norm * step) ** 2 + np.hypot(vx, vy) * w_norm * step * step)
    worst = np.inf
    face = 0
    for k in range(1, substeps + 1):
        x, y, c, s = _se2_pose(vx, vy, wz, dt * k / substeps)
        margin, f = _face_slacks_min(C, A, b, nf, c, s, x, y)
        d = margin - need
        if k == 1 or not (d >= worst):
            worst, face = d, f
            if d != d:
                break
    return worst, face


@_njit(numba.void(RO1, RO3, RO2, RO2, numba.float64, numba.int64, W2))
def _twists_kernel(
    C: np.ndarray, A: np.ndarray, b: np.ndarray, twists: np.ndarray, dt: float, substeps: int, out: np.ndarray
) -> None:
    """:func:`certify_twists` into ``out (N, 2)``: margin and face per scenario."""
    for n in range(A.shape[0]):
        nf = _n_faces(A[n], b[n])
        margin, face = _twist_margin(C, A[n], b[n], nf, twists[n, 0], twists[n, 1], twists[n, 2], dt, substeps)
        out[n, 0] = margin
        out[n, 1] = face


@_njit(numba.void(RO1, RO3, RO2, W2))
def _starts_kernel(C: np.ndarray, A: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """The certificates of the identity pose (:func:`certify` with no pose) of ``N`` stacked
    regions into ``out (N, 2)``: margin and face."""
    for n in range(A.shape[0]):
        margin, face = _face_slacks_min(C, A[n], b[n], _n_faces(A[n], b[n]), 1.0, 0.0, 0.0, 0.0)
        out[n, 0] = margin
        out[n, 1] = face


def start_margins(robot: Shape, A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Margins ``(N,)`` and faces ``(N,)`` of :func:`certify` (identity pose) for ``N`` stacked
    planar regions ``A (N, m, 2)``, ``b (N, m)`` (unit rows, padded by repeating a row), by the
    compiled check (:func:`_starts_kernel`)."""
    out = np.empty((A.shape[0], 2))
    _starts_kernel(
        check_table(robot), np.ascontiguousarray(A, dtype=np.float64), np.ascontiguousarray(b, dtype=np.float64), out
    )
    return out[:, 0].copy(), out[:, 1].astype(np.int64)
