"""Convex free polyhedra from a 3D lidar scan, grown around a rigid body (the 3D counterpart of
:mod:`envs.free_region`).

The SE(3) controller needs, each step, a convex polyhedron ``{x : A x <= b}`` in the body frame
that contains the whole body now and no sensed obstacle. The planar decomposition carries over
to 3D with an axis-aligned box as the body's outer set, for which every step below is exact:

1. ``F = [lo, hi]``, the body's axis-aligned bounding box in the body frame, from the support
   function on ``+-e_i`` (a :class:`~sos_safety.Box` is its own ``F``; for other shapes the box
   pokes out of the body near its corners and edges).
2. The seed ``S = F (+) [0, t*] d``: ``F`` swept along the unit vector ``d`` towards the target
   (the local reference position). ``dist(p, S) = min_{s in [0, t]} dist(p - s d, F)``, and
   ``f_p(s) = dist(p - s d, F)^2 = sum_i max(lo_i - x_i, 0, x_i - hi_i)^2`` with ``x = p - s d``
   is a convex, continuously differentiable, piecewise quadratic function of ``s`` with at most
   six breakpoints (where ``x_i`` crosses ``lo_i`` or ``hi_i``). Its derivative is nondecreasing
   and linear between breakpoints, so its zero lies between the last breakpoint (or ``0``) where
   it is ``<= 0`` and the first (or ``t``) where it is ``> 0``, by linear interpolation:
   :func:`swept_box_nearest`, vectorized over the points; the distance and the nearest point
   ``q`` are exact (to rounding). ``t*`` is the largest sweep (at most ``min(|target|, seed_length)``) that
   keeps every point ``p`` at least ``r_p = min(m_p, dist(p, F))`` from ``S`` (a point already
   closer than its allowance to the body is never approached further), less ``seed_backoff``;
   the first ``s`` with ``f_p(s) < r_p^2`` is the root of one quadratic piece
   (:func:`sweep_block`).
3. Every point ``p`` has the allowance ``m_p = margin + point_spacing_p / 2`` (how far a convex
   surface can bulge between beams). Points are taken by the distance of their allowance ball
   to ``S``, closest first; point ``p`` with ``q`` its nearest point of ``S`` gives the face
   ``n . x <= n . p - m'_p`` with ``n = (p - q) / |p - q|`` (``S`` lies in ``n . x <= n . q``),
   and every point whose ball lies beyond the face (``n . p' - m'_p' >= n . p - m'_p``) is
   dropped, until none is left. Dropping only balls that lie entirely beyond a face (not
   points whose centre alone is beyond it) is what makes every point keep its allowance: each
   ball is beyond its own face or beyond the face that dropped it.
4. Six axis-aligned faces ``box_margin`` beyond ``S`` (less where the box's corners would leave
   the lidar range, measured from the body origin) bound the region where the scan says
   nothing.
5. The allowance never cuts the body. A ball that would reach into ``S``
   (``|p - q| < m_p + _CONTAIN_PAD``; by step 2 only points about that close to ``F`` are) is
   *near*: its face comes from the body where its nearest point is known (an
   :class:`~sos_safety.Ellipsoid`, :func:`ellipsoid_normals`; its outer box pokes out of it by
   up to 0.12 m for semi-axes 0.25, 0.25, 0.075 m, where a point between the two could not be
   separated from ``S``), else from ``S`` as above (a box is its own ``F``), and its allowance
   is capped at ``min(m_p, min(c, rho_p) - _CONTAIN_PAD)``: ``rho_p`` the distance from the
   body (or ``S``) to ``p`` and ``c`` the smallest ``rho`` of the near points, the body's
   clearance (for shapes other than a box or an ellipsoid, their outer box's: lower). So the
   body keeps a region it may stay in or leave, and inside it its clearance to every scan point
   cannot drop below ``min(m_p, c)``; every other point keeps its full allowance.

Guarantees of a region built this way, in exact arithmetic: the body lies inside with
``_CONTAIN_PAD`` to spare, and so does ``S`` unless an ellipsoid's faces near it came from the
ellipsoid; every point's ball of radius ``min(m_p, c - _CONTAIN_PAD)`` lies beyond one face (the
full ``m_p`` for the points that are not near), so no point is strictly inside; the region lies
in the box of step 4. A point in (or within ``1e-9`` of) the body, or for other shapes in their
outer box, gives no face: the body overlaps it, or for those shapes it may or may not be cut
off by other faces. The result is checked either way: no point strictly inside (``A p < b``)
and :func:`sos_safety.certify` of the body; ``status`` says what happened
(:class:`FreeRegion3D`).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np

from sos_safety import ConfigError, Ellipsoid, GeometryError, InputError, Polytope, Pose3D, Shape3D, certify
from sos_safety.certificates import support_evaluator
from sos_safety.certify import sampling_resolution

logger = logging.getLogger(__name__)

#: Statuses of :class:`FreeRegion3D`.
REGION_STATUSES = ("ok", "last_valid", "invalid")

#: Every face keeps at least this clearance from the seed, so that rounding never uncertifies it.
_CONTAIN_PAD = 1e-9

#: Points closer than this to the seed have no usable face normal (treated as overlapping).
_TOUCH = 1e-9

#: The bounding box's corners stay this far inside the lidar range.
_RANGE_PAD = 1e-3

_BOX_NORMALS = np.vstack([np.eye(3), -np.eye(3)])
_BOX_NORMALS.setflags(write=False)


@dataclass(frozen=True, eq=False)
class FreeRegion3D:
    """A free polyhedron in the body frame and how it was obtained.

    Attributes:
        region: ``{x : A x <= b}`` (body frame, unit rows), always a valid 3D
            :class:`~sos_safety.Polytope`.
        status: ``"ok"`` (extracted from this scan: contains the body and no point),
            ``"last_valid"`` (this scan's region failed its checks; the last valid region, in the
            current body frame, still contains the body and no current point) or ``"invalid"``
            (neither: the body overlaps the scan). The documented stop: ``region`` is then the
            body's outer box shrunk by one half about its centre, which does not contain the
            body, so :class:`~sos_safety.SafeTwistController` returns the zero twist with status
            ``"unsafe_start"``.
        seed_length: the sweep ``t*`` of the seed towards the target, metres.
        n_points: points that were considered (those whose allowance ball reaches into the
            bounding box).
        footprint_margin: distance from the body to the nearest face (``certify`` margin).
        time: extraction wall time, seconds.
        seed_direction: the unit sweep direction ``d`` (body frame).
        clearance: ``c``, the body's distance to the nearest point among those whose allowance
            ball reaches into the seed (``inf`` when there is none; for shapes other than a box
            or an ellipsoid, their outer box's distance); those allowances are capped at it.
    """

    region: Polytope
    status: str
    seed_length: float
    n_points: int
    footprint_margin: float
    time: float
    seed_direction: np.ndarray | None = None
    clearance: float = math.inf


# ----------------------------------------------------------------------------------------------
# Exact distances to a box swept along a segment
# ----------------------------------------------------------------------------------------------
def box_distance_sq(P: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Squared Euclidean distance from points ``(N, 3)`` to the box ``[lo, hi]`` (0 inside)."""
    E = P - np.minimum(np.maximum(P, lo), hi)
    return (E[:, 0] * E[:, 0] + E[:, 1] * E[:, 1]) + E[:, 2] * E[:, 2]


def _candidates(P: np.ndarray, lo: np.ndarray, hi: np.ndarray, d: np.ndarray, t: float) -> np.ndarray:
    """``(N, 8)``: ``0``, ``t`` and the six breakpoints of ``f(s) = dist(p - s d, [lo, hi])^2`` (where
    ``p_i - s d_i`` crosses ``lo_i`` or ``hi_i``), clipped to ``[0, t]``; unsorted, ``0`` first.
    A coordinate that does not move (``|d_i| <= 1e-12``: over a sweep of metres it moves by less
    than the rounding of the others) gives ``0`` twice (harmless duplicates)."""
    inv = np.divide(1.0, d, out=np.zeros(3), where=np.abs(d) > 1e-12)
    B = np.empty((len(P), 8))
    B[:, 0] = 0.0
    B[:, 1] = t
    B[:, 2:5] = (P - lo) * inv
    B[:, 5:8] = (P - hi) * inv
    np.clip(B[:, 2:], 0.0, t, out=B[:, 2:])
    return B


def _excess(
    P: np.ndarray, S: np.ndarray, lo: np.ndarray, hi: np.ndarray, d: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """At the sweeps ``S (N, K)``: ``f = dist(p - s d, [lo, hi])^2`` and ``g = -d . e = f' / 2`` with
    ``e`` the vector from the box's nearest point to ``p - s d`` (one coordinate at a time)."""
    f = np.zeros(S.shape)
    g = np.zeros(S.shape)
    for i in range(3):
        x = P[:, i : i + 1] - S * d[i]
        e = x - np.minimum(np.maximum(x, lo[i]), hi[i])
        f += e * e
        g -= d[i] * e
    return f, g


def _minimizer(B: np.ndarray, g: np.ndarray, t: float) -> np.ndarray:
    """The minimizer over ``[0, t]`` of the convex ``f`` whose derivative (``2 g``) is known at the
    candidates ``B`` (which contain ``0``, ``t`` and every breakpoint): ``f'`` is nondecreasing and
    linear between breakpoints, so the zero lies between the last candidate with ``g <= 0`` and
    the first with ``g > 0``, with no breakpoint between them: linear interpolation is exact."""
    rows = np.arange(len(B))
    neg = g <= 0.0
    left = np.where(neg, B, -np.inf)
    i_l = left.argmax(axis=1)
    right = np.where(neg, np.inf, B)
    i_r = right.argmin(axis=1)
    sl, gl = left[rows, i_l], g[rows, i_l]
    sr, gr = right[rows, i_r], g[rows, i_r]
    both = np.isfinite(sl) & np.isfinite(sr)
    # All g > 0: the minimum is at 0 (sr = 0); all g <= 0: at t (sl = t).
    s = np.where(np.isfinite(sl), sl, 0.0)
    if both.any():
        w = np.divide(-gl, gr - gl, out=np.zeros_like(gl), where=both & (gr > gl))
        s = np.where(both, np.where(both, sl, 0.0) + w * (np.where(both, sr, 0.0) - np.where(both, sl, 0.0)), s)
    return np.minimum(np.maximum(s, 0.0), t)


def swept_box_nearest(
    points: np.ndarray, lo: np.ndarray, hi: np.ndarray, d: np.ndarray, t: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact nearest points of the swept box ``S = [lo, hi] (+) [0, t] d``.

    ``dist(p, S)^2 = min_{s in [0, t]} f(s)`` with ``f(s) = dist(p - s d, [lo, hi])^2``, a convex,
    continuously differentiable, piecewise quadratic function with at most six breakpoints; its
    minimizer is found from ``f'`` at the breakpoints (:func:`_minimizer`), vectorized.

    Args:
        points: ``(N, 3)`` query points.
        lo, hi: ``(3,)`` corners of the box (``lo <= hi``).
        d: ``(3,)`` sweep direction (the sweep is ``s d`` for ``s`` in ``[0, t]``).
        t: sweep length, ``>= 0``.

    Returns:
        ``(dist, E, s)``: the distances ``(N,)``, the vectors ``E = p - q`` from each nearest
        point ``q`` of ``S`` to its point ``(N, 3)`` (zero inside ``S``), and the sweep
        parameter of ``q`` (``q - s d`` is the nearest point of the box to ``p - s d``).
    """
    P = np.asarray(points, dtype=float).reshape(-1, 3)
    lo, hi, d, t = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float), np.asarray(d, dtype=float), float(t)
    if len(P) == 0:
        return np.zeros(0), np.zeros((0, 3)), np.zeros(0)
    B = _candidates(P, lo, hi, d, t)
    _, g = _excess(P, B, lo, hi, d)
    s = _minimizer(B, g, t)
    X = P - s[:, None] * d
    E = X - np.minimum(np.maximum(X, lo), hi)
    return np.sqrt(np.einsum("ij,ij->i", E, E)), E, s


def sweep_block(
    points: np.ndarray, radius: np.ndarray, lo: np.ndarray, hi: np.ndarray, d: np.ndarray, limit: float
) -> float:
    """The smallest ``s`` in ``[0, limit]`` at which some point comes closer to the moving box than
    ``r_p = min(radius_p, dist(p, [lo, hi]))``: ``dist(p - s d, [lo, hi]) < r_p``; ``inf`` when
    none does (a point already within its radius of the box stops the sweep only if the sweep
    approaches it).

    Exact: ``f`` decreases up to its minimizer ``s*``; where ``f(s*) < r^2`` the crossing lies
    between the last candidate before ``s*`` with ``f >= r^2`` and the first with ``f < r^2``
    (or ``s*``), an interval without breakpoints, on which ``f`` is one quadratic.

    Args:
        points: ``(N, 3)`` points.
        radius: ``(N,)`` radii, ``>= 0``.
        lo, hi: ``(3,)`` corners of the box.
        d: ``(3,)`` sweep direction.
        limit: the longest sweep.

    Returns:
        The sweep at which the first point comes too close, or ``inf``.
    """
    P = np.asarray(points, dtype=float).reshape(-1, 3)
    if len(P) == 0 or limit <= 0.0:
        return math.inf
    B = _candidates(P, lo, hi, d, float(limit))
    f, g = _excess(P, B, lo, hi, d)
    r2 = np.minimum(np.asarray(radius, dtype=float) ** 2, f[:, 0])  # f[:, 0]: the distance at s = 0
    s_min = _minimizer(B, g, float(limit))
    f_min, _ = _excess(P, s_min[:, None], lo, hi, d)
    hit = f_min[:, 0] < r2
    if not hit.any():
        return math.inf
    P, B, f, r2, s_min = P[hit], B[hit], f[hit], r2[hit], s_min[hit]
    before = B <= s_min[:, None]
    sl = np.where(before & (f >= r2[:, None]), B, -np.inf).max(axis=1)  # >= 0: B[:, 0] = 0 has f >= r2
    sr = np.minimum(np.where(before & (f < r2[:, None]), B, np.inf).min(axis=1), s_min)
    # f = a s^2 - 2 b s + c on [sl, sr], from the active set at its middle.
    X = P - (0.5 * (sl + sr))[:, None] * d
    below, above = X < lo, X > hi
    act = below | above
    U = np.where(act, P - np.where(below, lo, hi), 0.0)
    Dv = np.where(act, d, 0.0)
    a = np.einsum("ij,ij->i", Dv, Dv)
    b = np.einsum("ij,ij->i", Dv, U)
    c = np.einsum("ij,ij->i", U, U) - r2
    # The smaller root of a s^2 - 2 b s + c = 0; f decreases there, so b > 0 (stable form).
    root = np.divide(c, b + np.sqrt(np.maximum(b * b - a * c, 0.0)), out=sl.copy(), where=b > 0.0)
    return float(np.minimum(np.maximum(root, sl), sr).min())


def ellipsoid_normals(points: np.ndarray, semi_axes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Separating planes between an axis-aligned ellipsoid and points outside it.

    For ``p`` outside ``{x : sum_i x_i^2 / a_i^2 <= 1}`` the nearest point is
    ``q_i = a_i^2 p_i / (a_i^2 + lambda)`` with ``lambda > 0`` the root of
    ``sum_i a_i^2 p_i^2 / (a_i^2 + lambda)^2 = 1``, a convex decreasing function of ``lambda``:
    Newton's method from ``lambda = 0`` increases to it monotonically. The normal at ``q`` is
    ``n ~ p / (a^2 + lambda)``.

    Args:
        points: ``(N, 3)`` points.
        semi_axes: ``(3,)`` semi-axes ``a``.

    Returns:
        ``(n, rho)``: unit normals ``(N, 3)`` and ``rho = n . p - h(n)`` ``(N,)`` with ``h`` the
        ellipsoid's support function, the distance from the ellipsoid to ``p`` (the plane
        ``n . x = n . p - r`` separates the ellipsoid from the ball of radius ``r`` around ``p``
        whenever ``r <= rho``, whatever the accuracy of ``lambda``). ``rho <= 0`` for a point inside.
    """
    P = np.asarray(points, dtype=float).reshape(-1, 3)
    a2 = np.asarray(semi_axes, dtype=float) ** 2
    lam = np.zeros(len(P))
    outside = (P * P / a2).sum(axis=1) > 1.0
    for _ in range(200):
        w = P / (a2 + lam[:, None])
        g = (a2 * w * w).sum(axis=1) - 1.0
        slope = 2.0 * (a2 * w * w / (a2 + lam[:, None])).sum(axis=1)  # -g'
        step = np.divide(g, slope, out=np.zeros_like(g), where=outside & (slope > 0))
        lam = lam + np.maximum(step, 0.0)
        if not np.any(step > 1e-15 * (a2.max() + lam)):
            break
    w = P / (a2 + lam[:, None])
    norm = np.linalg.norm(w, axis=1)
    n = np.divide(w, norm[:, None], out=np.tile([1.0, 0.0, 0.0], (len(P), 1)), where=norm[:, None] > 0)
    rho = np.einsum("ij,ij->i", n, P) - np.sqrt((a2 * n * n).sum(axis=1))
    return n, rho


def seed_vertices(lo: np.ndarray, hi: np.ndarray, d: np.ndarray, t: float) -> np.ndarray:
    """The 16 points whose convex hull is the seed ``[lo, hi] (+) [0, t] d``."""
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    return np.vstack([corners, corners + t * np.asarray(d, dtype=float)])


# ----------------------------------------------------------------------------------------------
# Input checks
# ----------------------------------------------------------------------------------------------
def _points(points: object, what: str = "points") -> np.ndarray:
    try:
        P = np.asarray(points, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{what} must be a numeric (N, 3) array") from exc
    if P.size == 0:
        return np.zeros((0, 3))
    if P.ndim != 2 or P.shape[1] != 3:
        raise InputError(f"{what} must have shape (N, 3), got {P.shape}")
    if not np.all(np.isfinite(P)):
        raise InputError(f"{what} contains NaN or inf")
    return P


def _vector3(value: object, what: str) -> np.ndarray:
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{what} must be three numbers") from exc
    if v.shape != (3,):
        raise InputError(f"{what} must have shape (3,), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise InputError(f"{what} contains NaN or inf")
    return v


def _spacing(value: object, n: int) -> np.ndarray:
    try:
        s = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError("point_spacing must be a number or an (N,) array") from exc
    if s.ndim == 0:
        s = np.full(n, float(s))
    elif s.shape != (n,):
        raise InputError(f"point_spacing must be a number or have shape ({n},), got {s.shape}")
    if not np.all(np.isfinite(s)) or np.any(s < 0):
        raise InputError("point_spacing must be finite and >= 0")
    return s


def _setting(name: str, value: object, positive: bool) -> float:
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or (value <= 0 if positive else value < 0):
        bound = "> 0" if positive else ">= 0"
        raise ConfigError(f"free region {name} must be a finite number {bound}, got {value!r}")
    return float(value)


def _any_strictly_inside(region: Polytope, points: np.ndarray) -> bool:
    """Whether some point has ``A p < b`` on every face: one face at a time on the points still
    inside the faces before it (the first faces, the bounding box, leave few), in elementwise
    arithmetic (a multithreaded BLAS product of a few thousand points by a few dozen faces can
    take milliseconds on a busy machine)."""
    X, Y, Z = points[:, 0], points[:, 1], points[:, 2]
    for (a0, a1, a2), bk in zip(region.A.tolist(), region.b.tolist(), strict=True):
        if X.size == 0:
            return False
        keep = X * a0 + Y * a1 + Z * a2 < bk
        X, Y, Z = X[keep], Y[keep], Z[keep]
    return X.size > 0


# ----------------------------------------------------------------------------------------------
# Extraction
# ----------------------------------------------------------------------------------------------
class FreeRegionExtractor3D:
    """Builds free polyhedra for one 3D body (precomputes its outer box) and keeps the last valid
    region of an episode in the world frame.

    Args:
        robot: the body, a :class:`~sos_safety.Shape3D` in the body frame.
        margin: distance in metres every face keeps from every point, on top of half the point's
            spacing (capped near the body, see the module docstring).
        lidar_range: the lidar's range from the body origin; the region stays inside it.
        seed_length: longest sweep of the seed towards the target, metres.
        seed_backoff: the sweep stops this far before the first point it would come too close to.
        box_margin: the bounding box extends this far beyond the seed, metres (less where its
            corners would leave the lidar range).

    Raises:
        GeometryError: ``robot`` is not a 3D shape.
        ConfigError: a setting is not a finite number in range, or the seed could reach beyond
            the lidar range.
    """

    def __init__(
        self,
        robot: Shape3D,
        *,
        margin: float = 0.05,
        lidar_range: float = 8.0,
        seed_length: float = 1.5,
        seed_backoff: float = 0.05,
        box_margin: float = 1.0,
    ):
        if not isinstance(robot, Shape3D):
            raise GeometryError(f"robot must be a 3D sos_safety shape (Shape3D), got {type(robot).__name__}")
        self.robot = robot
        self.margin = _setting("margin", margin, positive=False)
        self.lidar_range = _setting("lidar_range", lidar_range, positive=True)
        self.seed_length = _setting("seed_length", seed_length, positive=False)
        self.seed_backoff = _setting("seed_backoff", seed_backoff, positive=False)
        self.box_margin = _setting("box_margin", box_margin, positive=True)
        # F: the support function on +-e_i (closed form, or an SOS upper bound for general sets).
        h = np.asarray(support_evaluator(robot)(_BOX_NORMALS), dtype=float)
        if not np.all(np.isfinite(h)):
            raise GeometryError("the robot's support function is not finite on the axes")
        self.lo, self.hi = -h[3:], h[:3].copy()
        far = float(np.linalg.norm(np.maximum(np.abs(self.lo), np.abs(self.hi))))
        if far + self.seed_length >= self.lidar_range - _RANGE_PAD:
            raise ConfigError(
                f"the seed (outer box reach {far:.3g} m + seed_length {self.seed_length:.3g} m) must stay "
                f"inside lidar_range {self.lidar_range:.3g} m"
            )
        # Near the body, an ellipsoid's faces come from the ellipsoid itself (its outer box pokes
        # out of it by up to 0.12 m on a 0.5 x 0.5 x 0.15 m body); other shapes use the seed's.
        self._semi_axes = np.asarray(robot.semi_axes, dtype=float) if isinstance(robot, Ellipsoid) else None
        # Faces keep this far from the seed (certify() checks general shapes on boundary samples).
        self._pad = sampling_resolution(robot) + _CONTAIN_PAD
        # The documented stop: F shrunk by one half about its centre, inside the body's box.
        centre, half = 0.5 * (self.lo + self.hi), 0.25 * (self.hi - self.lo)
        stop = Polytope._trusted(_BOX_NORMALS.copy(), np.concatenate([centre + half, half - centre]))
        self._stop = (stop, certify(robot, stop).margin)
        self._last_valid: tuple[Polytope, Pose3D] | None = None

    def reset(self) -> None:
        """Forget the last valid region (call at episode start)."""
        self._last_valid = None

    def unknown(self) -> FreeRegion3D:
        """The documented stop for when nothing is known yet (a lost first scan): status
        ``"invalid"`` and a region that does not contain the body, so the controller stops."""
        stop, stop_margin = self._stop
        return FreeRegion3D(stop, "invalid", 0.0, 0, stop_margin, 0.0)

    # ------------------------------------------------------------------------------------------
    def build(
        self, points: np.ndarray, target: np.ndarray, spacing: np.ndarray
    ) -> tuple[Polytope, float, int, np.ndarray, float]:
        """The region for checked ``points`` ``(N, 3)`` (body frame), ``target`` ``(3,)`` and the
        per-point ``spacing`` ``(N,)``, unchecked (see :meth:`extract`).

        Returns:
            ``(region, seed_length, n_points_considered, d, clearance)``.
        """
        P, lo, hi = points, self.lo, self.hi
        m_all = self.margin + 0.5 * spacing
        dist = float(np.linalg.norm(target))
        d = target / dist if dist > 1e-9 else np.array([1.0, 0.0, 0.0])
        limit = min(dist, self.seed_length) if dist > 1e-9 else 0.0

        # 2. The sweep: only points whose allowance ball reaches the box around the longest
        # sweep can stop it; each keeps r_p = min(m_p, dist(p, F)) from the seed.
        t = limit
        if limit > 0.0 and len(P):
            reach_lo = lo + np.minimum(0.0, limit * d)
            reach_hi = hi + np.maximum(0.0, limit * d)
            near = np.all((P + m_all[:, None] > reach_lo) & (P - m_all[:, None] < reach_hi), axis=1)
            if near.any():
                Pn = P[near]
                t_hit = sweep_block(Pn, m_all[near], lo, hi, d, limit)
                if self._semi_axes is not None:  # nor towards a point between the ellipsoid and F
                    in_F = Pn[box_distance_sq(Pn, lo, hi) == 0.0]
                    n_e, rho_e = ellipsoid_normals(in_F, self._semi_axes)
                    if np.any((rho_e > _TOUCH) & (n_e @ d > 0.0)):
                        t_hit = 0.0
                if t_hit <= limit:
                    t = min(max(t_hit - self.seed_backoff, 0.0), limit)

        # 4. The bounding box around S, its corners inside the lidar range.
        s_lo, s_hi = lo + np.minimum(0.0, t * d), hi + np.maximum(0.0, t * d)
        u = np.maximum(np.abs(s_lo), np.abs(s_hi))
        rr = self.lidar_range - _RANGE_PAD
        su, uu = float(u.sum()), float(u @ u)
        root = (-su + math.sqrt(max(su * su - 3.0 * (uu - rr * rr), 0.0))) / 3.0  # |u + g 1| = rr
        grow = min(self.box_margin, max(root, 0.0))
        box_b = np.concatenate([s_hi + grow, grow - s_lo])
        box_lo, box_hi = s_lo - grow, s_hi + grow

        # Only balls that reach into the box matter (the others lie beyond a box face).
        inside = np.all((P + m_all[:, None] > box_lo) & (P - m_all[:, None] < box_hi), axis=1)
        P, m = P[inside], m_all[inside]
        n_considered = len(P)
        A, b = _BOX_NORMALS.copy(), box_b
        clearance = math.inf
        if len(P):
            D, E, _ = swept_box_nearest(P, lo, hi, d, t)
            # A ball that would reach into S is near: its face comes from the body (an
            # ellipsoid's own nearest point), else from S; rho is how far the face could move
            # towards the point before it reaches the body (or S).
            near = D < m + self._pad
            N = np.divide(E, D[:, None], out=np.zeros_like(E), where=D[:, None] > 0.0)
            rho = D.copy()
            if self._semi_axes is not None and near.any():
                N[near], rho[near] = ellipsoid_normals(P[near], self._semi_axes)
            face = rho > _TOUCH  # points in (or on) the body or seed give no face: left to the check
            if np.any(near & face):
                clearance = float(rho[near & face].min())
            P, m, rho, N, near = P[face], m[face], rho[face], N[face], near[face]
        if len(P):
            # 5. The cap: a near ball shrinks to min(m, min(c, rho) - pad) (c = the clearance).
            m = np.where(near, np.maximum(np.minimum(m, np.minimum(clearance, rho) - self._pad), 0.0), m)
            off = np.einsum("ij,ij->i", N, P) - m
            # 3. Faces, closest ball first; drop every ball that lies beyond the new face.
            remaining = np.argsort(rho - m, kind="stable")
            chosen = []
            while remaining.size:
                i = int(remaining[0])
                chosen.append(i)
                rest = remaining[1:]
                keep = np.take(P, rest, axis=0) @ N[i] - np.take(m, rest) < off[i]
                remaining = rest[keep]
            A = np.vstack([A, N[chosen]])
            b = np.concatenate([b, off[chosen]])
        # Unit rows, finite, inside the box; extract() checks that the body is contained.
        return Polytope._trusted(A, b), t, n_considered, d, clearance

    def _usable(self, region: Polytope, P: np.ndarray) -> tuple[bool, float]:
        """Whether ``region`` contains the body and no point strictly; the body's margin."""
        cert = certify(self.robot, region)
        if not cert.contained:
            return False, cert.margin
        if _any_strictly_inside(region, P):
            return False, cert.margin
        return True, cert.margin

    def _extract(
        self, points: object, target: object, point_spacing: object, fallback, pose: Pose3D | None
    ) -> FreeRegion3D:
        t0 = time.perf_counter()
        P = _points(points)
        tgt = _vector3(target, "target")
        spacing = _spacing(point_spacing, len(P))
        region, seed, n, d, clearance = self.build(P, tgt, spacing)
        usable, margin = self._usable(region, P)
        if usable:
            if pose is not None:
                self._last_valid = (region, pose)
            return FreeRegion3D(region, "ok", seed, n, margin, time.perf_counter() - t0, d, clearance)
        last = fallback()
        if last is not None:
            usable, last_margin = self._usable(last, P)
            if usable:
                logger.debug("free region failed its check (margin %.3g m); reusing the last valid one", margin)
                return FreeRegion3D(last, "last_valid", seed, n, last_margin, time.perf_counter() - t0, d, clearance)
        logger.debug("no valid free region: the body overlaps the scan (margin %.3g m)", margin)
        stop, stop_margin = self._stop
        return FreeRegion3D(stop, "invalid", seed, n, stop_margin, time.perf_counter() - t0, d, clearance)

    def extract(
        self,
        points_body: np.ndarray,
        target_body: np.ndarray,
        pose_world: Pose3D | None = None,
        point_spacing: np.ndarray | float = 0.0,
    ) -> FreeRegion3D:
        """Build and check the region; fall back to the last valid one if the check fails.

        Args:
            points_body: ``(N, 3)`` lidar points in the body frame.
            target_body: ``(3,)`` the local reference position in the body frame.
            pose_world: the body's world pose; the last valid region is kept with it and moved
                into the current body frame when needed (``None``: no fallback this step).
            point_spacing: the spacing of each point to its neighbours in the scan, metres (a
                number or ``(N,)``).

        Returns:
            The :class:`FreeRegion3D`.

        Raises:
            InputError: malformed points, target, spacing or pose.
        """
        pose = None if pose_world is None else Pose3D.coerce(pose_world, "pose_world")

        def fallback() -> Polytope | None:
            if self._last_valid is None or pose is None:
                return None
            last_region, last_pose = self._last_valid
            return last_region.transform(pose.relative_to(last_pose))

        return self._extract(points_body, target_body, point_spacing, fallback, pose)


def extract_free_region_3d(
    points: np.ndarray,
    robot: Shape3D,
    target: np.ndarray,
    *,
    point_spacing: np.ndarray | float = 0.0,
    margin: float = 0.05,
    lidar_range: float = 8.0,
    seed_length: float = 1.5,
    seed_backoff: float = 0.05,
    box_margin: float = 1.0,
    last_valid: Polytope | None = None,
) -> FreeRegion3D:
    """One free polyhedron for ``robot`` from ``points`` (see the module docstring).

    Args:
        points: ``(N, 3)`` lidar points in the body frame.
        robot: the body (:class:`~sos_safety.Shape3D`, body frame).
        target: ``(3,)`` the local reference position in the body frame (the seed's direction).
        point_spacing: per-point spacing to the neighbouring beams' points, metres.
        margin, lidar_range, seed_length, seed_backoff, box_margin: see
            :class:`FreeRegionExtractor3D`.
        last_valid: a region in the current body frame to fall back to when this scan's region
            fails its checks (used only if it contains the body and no current point).

    Returns:
        The :class:`FreeRegion3D`.

    Raises:
        GeometryError: ``robot`` is not a 3D shape.
        ConfigError: a setting is out of range.
        InputError: malformed points, target, spacing or ``last_valid``.
    """
    if last_valid is not None and not (isinstance(last_valid, Polytope) and last_valid.dim == 3):
        raise InputError(f"last_valid must be a 3D Polytope or None, got {last_valid!r}")
    extractor = FreeRegionExtractor3D(
        robot,
        margin=margin,
        lidar_range=lidar_range,
        seed_length=seed_length,
        seed_backoff=seed_backoff,
        box_margin=box_margin,
    )
    return extractor._extract(points, target, point_spacing, lambda: last_valid, None)
