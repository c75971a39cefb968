"""Robot shapes and free regions as semialgebraic sets in the plane, and planar poses.

Everything is expressed in the robot's body frame ``{b}`` at time ``t`` (x forward, y left).

* A robot shape ``A = {x in R^2 : f_j(x) >= 0, j = 1..a}`` (paper eq. def:robot_obstacles):
  :class:`Polygon` (``f_j`` affine), :class:`Ellipse` (one quadratic) or a general
  :class:`SemialgebraicSet` (any polynomials, e.g. a superellipse).
* A free region ``B = {x : A x <= b}``: :class:`Polytope`, whose faces give the paper's
  ``f_{B_i}(x) = b_i - a_i^T x >= 0``.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np

from .exceptions import GeometryError, InputError
from .polynomials import Polynomial

_AREA_TOL = 1e-12


# --------------------------------------------------------------------------------------------
# Poses
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Pose2D:
    """A planar pose ``(x, y, yaw)``: the frame ``{b'}`` expressed in a parent frame ``{b}``.

    A point ``q`` given in ``{b'}`` is ``R(yaw) q + (x, y)`` in ``{b}``.
    """

    x: float
    y: float
    yaw: float

    def __post_init__(self) -> None:
        x, y, yaw = self.x, self.y, self.yaw
        if type(x) is float and type(y) is float and type(yaw) is float:  # the common case, checked fast
            if math.isfinite(x) and math.isfinite(y) and math.isfinite(yaw):
                return
        for name in ("x", "y", "yaw"):
            value = getattr(self, name)
            try:
                value = float(value)
            except (TypeError, ValueError) as exc:
                raise InputError(f"Pose2D.{name} must be a real number, got {value!r}") from exc
            if not math.isfinite(value):
                raise InputError(f"Pose2D.{name} must be finite, got {value}")
            object.__setattr__(self, name, value)

    @classmethod
    def from_rt(cls, rotation: np.ndarray, translation: np.ndarray) -> Pose2D:
        """From a 2x2 rotation matrix and a translation."""
        rotation = np.asarray(rotation, dtype=float)
        translation = np.asarray(translation, dtype=float).reshape(2)
        return cls(translation[0], translation[1], math.atan2(rotation[1, 0], rotation[0, 0]))

    @classmethod
    def coerce(cls, value: Pose2D | Sequence[float] | np.ndarray, what: str = "pose") -> Pose2D:
        """Accept a :class:`Pose2D` or an ``(x, y, yaw)`` sequence, with a clear error otherwise."""
        if isinstance(value, Pose2D):
            return value
        arr = np.asarray(value, dtype=float) if not isinstance(value, str) else None
        if arr is None or arr.shape != (3,):
            raise InputError(f"{what} must be a Pose2D or (x, y, yaw), got {value!r}")
        return cls(*arr)

    @property
    def translation(self) -> np.ndarray:
        return np.array([self.x, self.y])

    @property
    def rotation(self) -> np.ndarray:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([[c, -s], [s, c]])

    def as_array(self) -> np.ndarray:
        return np.array([self.x, self.y, self.yaw])

    def compose(self, other: Pose2D) -> Pose2D:
        """``self * other``: ``other`` given in this pose's frame, returned in the parent frame."""
        # The arrays of .rotation and .translation, built directly (the same product and sum).
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        p = np.array(((c, -s), (s, c))) @ np.array((other.x, other.y)) + np.array((self.x, self.y))
        x, y = p.tolist()
        return Pose2D(x, y, wrap_angle(self.yaw + other.yaw))

    def inverse(self) -> Pose2D:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        x, y = (-np.array(((c, -s), (s, c))).T @ np.array((self.x, self.y))).tolist()
        return Pose2D(x, y, -self.yaw)

    def relative_to(self, frame: Pose2D) -> Pose2D:
        """This pose expressed in ``frame`` (both given in the same parent frame)."""
        return frame.inverse().compose(self)

    def transform(self, points: np.ndarray) -> np.ndarray:
        """Map points ``(N, 2)`` from this pose's frame to the parent frame."""
        pts = np.asarray(points, dtype=float)
        return pts @ self.rotation.T + self.translation


def wrap_angle(a: float) -> float:
    """Wrap an angle to ``[-pi, pi)``."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


# --------------------------------------------------------------------------------------------
# Half-plane helpers
# --------------------------------------------------------------------------------------------
def _as_matrix(name: str, value: object, cols: int | None = None) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise GeometryError(f"{name} must be a numeric array") from exc
    if arr.ndim != 2 or (cols is not None and arr.shape[1] != cols):
        want = f"(n, {cols})" if cols is not None else "2-D"
        raise GeometryError(f"{name} must have shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise GeometryError(f"{name} contains NaN or inf")
    return arr


def _normalize_halfplanes(A: np.ndarray, b: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray]:
    norms = np.linalg.norm(A, axis=1)
    if np.any(norms < 1e-12):
        bad = int(np.argmin(norms))
        raise GeometryError(f"{what}: row {bad} of A is (numerically) zero")
    return A / norms[:, None], b / norms


def _check_bounded(A: np.ndarray, what: str) -> None:
    """``{A x <= b}`` is bounded iff the unit normals leave no angular gap of pi or more."""
    angles = np.sort(np.arctan2(A[:, 1], A[:, 0]))
    gaps = np.diff(np.concatenate([angles, angles[:1] + 2.0 * math.pi]))
    if A.shape[0] < 3 or gaps.max() >= math.pi - 1e-9:
        raise GeometryError(
            f"{what} is unbounded: the face normals must surround the origin "
            f"(largest angular gap {math.degrees(gaps.max()):.1f} deg >= 180 deg)"
        )


@lru_cache(maxsize=64)
def _pairs(m: int) -> tuple[np.ndarray, np.ndarray]:
    return np.triu_indices(m, 1)


def halfplane_vertices(A: np.ndarray, b: np.ndarray, what: str = "region") -> np.ndarray:
    """Vertices (counter-clockwise) of the bounded polygon ``{A x <= b}``; rows of ``A`` unit.

    Raises :class:`GeometryError` when the polygon is empty or has zero area.
    """
    i, j = _pairs(A.shape[0])
    det = A[i, 0] * A[j, 1] - A[i, 1] * A[j, 0]
    ok = np.abs(det) > 1e-12
    i, j, det = i[ok], j[ok], det[ok]
    pts = np.empty((len(i), 2))
    pts[:, 0] = (b[i] * A[j, 1] - b[j] * A[i, 1]) / det
    pts[:, 1] = (A[i, 0] * b[j] - A[j, 0] * b[i]) / det
    scale = 1.0 + np.abs(b).max()
    pts = pts[(pts @ A.T <= b + 1e-9 * scale).all(axis=1)]
    if pts.shape[0] < 3:
        raise GeometryError(f"{what} is empty or degenerate (A x <= b has no interior)")
    centre = pts.mean(axis=0)
    pts = pts[np.argsort(np.arctan2(pts[:, 1] - centre[1], pts[:, 0] - centre[0]))]
    # Drop duplicates (several lines through one vertex).
    gap = np.abs(pts - np.concatenate([pts[-1:], pts[:-1]])).sum(axis=1)
    keep = gap > 1e-10 * scale
    pts = pts[keep] if keep.sum() >= 3 else pts
    if polygon_area(pts) <= _AREA_TOL * scale**2:
        raise GeometryError(f"{what} is degenerate: zero area")
    return pts


def polygon_area(vertices: np.ndarray) -> float:
    """Signed area (positive for counter-clockwise order)."""
    x, y = vertices[:, 0], vertices[:, 1]
    return 0.5 * float(x[:-1] @ y[1:] - y[:-1] @ x[1:] + x[-1] * y[0] - y[-1] * x[0])


# --------------------------------------------------------------------------------------------
# Robot shapes
# --------------------------------------------------------------------------------------------
class Shape(ABC):
    """A compact robot shape ``A = {x : f_j(x) >= 0}`` in the body frame.

    Subclasses define the polynomials ``f_j``, the half-degrees of the SOS multipliers
    ``sigma_0, sigma_1..sigma_a`` used in the truncated quadratic module
    ``QM_2k[f] = {sigma_0 + sum_j f_j sigma_j}`` (paper eq. add_safety_condition_qm), and an upper
    bound on ``max |x|`` over the shape.
    """

    dim: int = 2

    @property
    @abstractmethod
    def polynomials(self) -> tuple[Polynomial, ...]:
        """The ``f_j`` with ``A = {x : f_j(x) >= 0}``."""

    @property
    @abstractmethod
    def multiplier_half_degrees(self) -> tuple[int, ...]:
        """``(d_0, d_1, ..., d_a)``: ``sigma_j`` is a Gram form on ``[x]_{d_j}``."""

    @property
    @abstractmethod
    def radius(self) -> float:
        """An upper bound on ``max_{x in A} |x|`` (the circumradius about the body origin)."""

    def support(self, directions: np.ndarray) -> np.ndarray | None:
        """Exact support function ``h_A(d) = max_{x in A} d^T x`` for rows ``d``, or ``None``.

        Shapes for which the lowest-order quadratic-module certificate is exact (polygons by
        Farkas' lemma, the ellipse by the S-lemma) return it in closed form; general sets return
        ``None`` and the controller computes the SOS bound instead.
        """
        return None

    @abstractmethod
    def boundary(self, n: int = 256) -> np.ndarray:
        """Points ``(n, 2)`` on the boundary, counter-clockwise (for drawing and sampling)."""

    def contains(self, points: np.ndarray, tol: float = 0.0) -> np.ndarray:
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        return np.all([f(pts) >= -tol for f in self.polynomials], axis=0)


class AffineFaces:
    """The shape interface of a convex polytope robot (polygon or polyhedron), given its
    ``vertices``, unit outward face ``normals`` ``g_j`` and ``offsets`` ``h_j``: ``f_j = h_j - g_j^T x``
    with constant SOS multipliers (Farkas' lemma, exact), and the support function from the
    vertices."""

    vertices: np.ndarray
    normals: np.ndarray
    offsets: np.ndarray

    @cached_property
    def polynomials(self) -> tuple[Polynomial, ...]:
        return tuple(Polynomial.linear(h, -g) for g, h in zip(self.normals, self.offsets, strict=True))

    @property
    def multiplier_half_degrees(self) -> tuple[int, ...]:
        return (0,) * (1 + len(self.offsets))

    @cached_property
    def radius(self) -> float:
        return float(np.linalg.norm(self.vertices, axis=1).max())

    def support(self, directions: np.ndarray) -> np.ndarray:
        return (np.asarray(directions) @ self.vertices.T).max(axis=-1)

    def contains(self, points: np.ndarray, tol: float = 0.0) -> np.ndarray:
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        return np.all(pts @ self.normals.T <= self.offsets + tol, axis=1)


class Polygon(AffineFaces, Shape):
    """A convex polygon given by its vertices ``(n, 2)`` in boundary order (either direction).

    As a semialgebraic set ``{x : h_j - g_j^T x >= 0}`` with one affine ``f_j`` per edge. The SOS
    multipliers are nonnegative constants (the paper's choice); for affine data this
    certificate is exactly Farkas' lemma, so it is tight.
    """

    def __init__(self, vertices: np.ndarray | Sequence[Sequence[float]]):
        V = _as_matrix("Polygon vertices", vertices, cols=2)
        if V.shape[0] < 3:
            raise GeometryError(f"a polygon needs at least 3 vertices, got {V.shape[0]}")
        scale = max(1.0, float(np.abs(V).max()))
        edges = np.roll(V, -1, axis=0) - V
        if np.any(np.linalg.norm(edges, axis=1) <= 1e-12 * scale):
            raise GeometryError("degenerate polygon: repeated consecutive vertices")
        area = polygon_area(V)
        if abs(area) <= _AREA_TOL * scale**2:
            raise GeometryError("degenerate polygon: zero area")
        if area < 0:
            V = V[::-1].copy()
            edges = np.roll(V, -1, axis=0) - V
        cross = edges[:, 0] * np.roll(edges, -1, axis=0)[:, 1] - edges[:, 1] * np.roll(edges, -1, axis=0)[:, 0]
        lengths = np.linalg.norm(edges, axis=1)
        if np.any(cross <= 1e-9 * lengths * np.roll(lengths, -1)):
            raise GeometryError(
                "polygon is not strictly convex, or its vertices are not in boundary order "
                "(collinear or reflex vertex found)"
            )
        self.vertices = V
        normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1) / lengths[:, None]
        self.normals = normals  # outward unit normals g_j
        self.offsets = np.einsum("ij,ij->i", normals, V)  # h_j
        # Winding check: a convex polygon's edges turn by exactly 2 pi in total.
        turn = np.arctan2(cross, np.einsum("ij,ij->i", edges, np.roll(edges, -1, axis=0))).sum()
        if abs(turn - 2.0 * math.pi) > 1e-6:
            raise GeometryError("polygon vertices wind more than once: not a simple convex polygon")

    # named constructors ------------------------------------------------------------------------
    @classmethod
    def from_halfplanes(cls, G: np.ndarray, h: np.ndarray) -> Polygon:
        """The polygon ``{x : G x <= h}`` (must be bounded with nonempty interior)."""
        G = _as_matrix("Polygon half-plane matrix", G, cols=2)
        h = np.asarray(h, dtype=float).reshape(-1)
        if h.shape[0] != G.shape[0] or not np.all(np.isfinite(h)):
            raise GeometryError("Polygon half-plane offsets must be finite with one per row")
        G, h = _normalize_halfplanes(G, h, "polygon")
        _check_bounded(G, "polygon")
        return cls(halfplane_vertices(G, h, "polygon"))

    @classmethod
    def rectangle(cls, length: float = 0.63, width: float = 0.3) -> Polygon:
        """Axis-aligned rectangle centred on the origin, ``length`` along x (forward)."""
        L, W = _positive("length", length) / 2, _positive("width", width) / 2
        return cls([[L, W], [-L, W], [-L, -W], [L, -W]])

    @classmethod
    def triangle(cls, length: float = 0.6, width: float = 0.45) -> Polygon:
        """Isosceles triangle pointing forward, centroid on the origin."""
        L, W = _positive("length", length), _positive("width", width)
        return cls([[2 * L / 3, 0.0], [-L / 3, W / 2], [-L / 3, -W / 2]])

    @classmethod
    def diamond(cls, length: float = 0.6, width: float = 0.4) -> Polygon:
        """Rhombus with vertices ``(+-length/2, 0)`` and ``(0, +-width/2)``."""
        L, W = _positive("length", length) / 2, _positive("width", width) / 2
        return cls([[L, 0.0], [0.0, W], [-L, 0.0], [0.0, -W]])

    @classmethod
    def hexagon(cls, radius: float = 0.3) -> Polygon:
        """Regular hexagon of circumradius ``radius`` with a vertex pointing forward."""
        r = _positive("radius", radius)
        a = np.arange(6) * math.pi / 3
        return cls(np.stack([r * np.cos(a), r * np.sin(a)], axis=1))

    def boundary(self, n: int = 256) -> np.ndarray:
        return self.vertices.copy()

    def __repr__(self) -> str:
        return f"Polygon({np.array2string(self.vertices, precision=4, separator=', ')})"


class Ellipse(Shape):
    """Axis-aligned ellipse ``{x : 1 - x_1^2/a^2 - x_2^2/b^2 >= 0}`` centred on the origin.

    Multipliers: a degree-2 SOS ``sigma_0`` and a constant ``sigma_1`` (the paper's choice),
    which is exact by the S-lemma.
    """

    def __init__(self, semi_axes: Sequence[float] = (0.3, 0.15)):
        try:
            a, b = (float(s) for s in semi_axes)
        except (TypeError, ValueError) as exc:
            raise GeometryError(f"Ellipse semi_axes must be two numbers, got {semi_axes!r}") from exc
        self.semi_axes = (_positive("semi_axes[0]", a), _positive("semi_axes[1]", b))

    @cached_property
    def polynomials(self) -> tuple[Polynomial, ...]:
        a, b = self.semi_axes
        return (Polynomial({(0, 0): 1.0, (2, 0): -1.0 / a**2, (0, 2): -1.0 / b**2}),)

    @property
    def multiplier_half_degrees(self) -> tuple[int, ...]:
        return (1, 0)

    @property
    def radius(self) -> float:
        return max(self.semi_axes)

    def support(self, directions: np.ndarray) -> np.ndarray:
        d = np.asarray(directions)
        a, b = self.semi_axes
        return np.sqrt((a * d[..., 0]) ** 2 + (b * d[..., 1]) ** 2)

    def boundary(self, n: int = 256) -> np.ndarray:
        t = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
        a, b = self.semi_axes
        return np.stack([a * np.cos(t), b * np.sin(t)], axis=1)

    def __repr__(self) -> str:
        return f"Ellipse(semi_axes={self.semi_axes})"


class SemialgebraicSet(Shape):
    """A general compact shape ``{x : f_j(x) >= 0}`` given by polynomial inequalities.

    Args:
        polynomials: the ``f_j`` (:class:`Polynomial` in two variables).
        order: relaxation order ``k`` of the quadratic module: ``sigma_0`` has degree ``2k`` and
            ``sigma_j`` degree ``2k - deg f_j`` (rounded down to even). Defaults to the lowest,
            ``ceil(max_j deg f_j / 2)``; raise it for a tighter (never looser) certificate.
        interior_point: a point with every ``f_j > 0``; the set must be star-shaped about it
            (true for convex sets), which the boundary sampling of :func:`sos_safety.certify`
            relies on.

    The circumradius is the SOS bound ``min {gamma : gamma - |x|^2 in QM_2k[f]}``, so a set that
    is not certifiably bounded at this order is rejected (add a redundant ball constraint, as the
    paper's Remark on archimedeanness suggests).
    """

    def __init__(
        self,
        polynomials: Sequence[Polynomial],
        order: int | None = None,
        interior_point: Sequence[float] = (0.0, 0.0),
    ):
        polys = tuple(polynomials)
        if not polys or not all(isinstance(p, Polynomial) and p.n_vars == 2 for p in polys):
            raise GeometryError("SemialgebraicSet needs a non-empty list of Polynomial in 2 variables")
        max_deg = max(p.degree for p in polys)
        k = math.ceil(max_deg / 2) if order is None else int(order)
        if 2 * k < max_deg:
            raise GeometryError(f"relaxation order {k} is below ceil(max deg f / 2) = {math.ceil(max_deg / 2)}")
        x0 = np.asarray(interior_point, dtype=float)
        if x0.shape != (2,) or not np.all(np.isfinite(x0)):
            raise GeometryError("interior_point must be two finite numbers")
        values = np.array([p(x0) for p in polys])
        if np.any(values <= 0):
            raise GeometryError(
                f"interior_point {tuple(x0)} is not strictly inside the set (f_j values {np.round(values, 6).tolist()})"
            )
        self._polys = polys
        self.order = k
        self.interior_point = x0
        self._half_degrees = (k,) + tuple((2 * k - p.degree) // 2 for p in polys)
        from .certificates import sos_upper_bounds  # local import: certificates uses Shape

        r2 = sos_upper_bounds(self, [Polynomial({(2, 0): 1.0, (0, 2): 1.0})])[0]
        if not np.isfinite(r2):
            raise GeometryError(
                "the set is not certifiably bounded at this order: add a redundant ball "
                "constraint r^2 - |x|^2 >= 0 or raise `order`"
            )
        self._radius = math.sqrt(max(r2, 0.0))

    @classmethod
    def superellipse(cls, a: float = 0.32, b: float = 0.16, exponent: int = 4) -> SemialgebraicSet:
        """``{x : 1 - (x_1/a)^p - (x_2/b)^p >= 0}`` for an even ``p`` (4 gives a rounded box)."""
        a, b = _positive("a", a), _positive("b", b)
        if exponent < 2 or exponent % 2:
            raise GeometryError(f"superellipse exponent must be an even integer >= 2, got {exponent}")
        f = Polynomial({(0, 0): 1.0, (exponent, 0): -(a**-exponent), (0, exponent): -(b**-exponent)})
        shape = cls([f])
        shape._closed_form = (a, b, exponent)
        return shape

    @property
    def polynomials(self) -> tuple[Polynomial, ...]:
        return self._polys

    @property
    def multiplier_half_degrees(self) -> tuple[int, ...]:
        return self._half_degrees

    @property
    def radius(self) -> float:
        return self._radius

    @cached_property
    def _boundary_samples(self) -> np.ndarray:
        return self.boundary(2048)

    def boundary(self, n: int = 256) -> np.ndarray:
        """Boundary points on ``n`` rays from ``interior_point`` (bisection to 1e-12 relative)."""
        t = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
        d = np.stack([np.cos(t), np.sin(t)], axis=1)
        lo = np.zeros(n)
        hi = np.full(n, 2.0 * self.radius + float(np.linalg.norm(self.interior_point)) + 1e-9)
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            inside = self.contains(self.interior_point + mid[:, None] * d)
            lo = np.where(inside, mid, lo)
            hi = np.where(inside, hi, mid)
        return self.interior_point + lo[:, None] * d

    def __repr__(self) -> str:
        return f"SemialgebraicSet({list(self._polys)}, order={self.order})"


def _positive(name: str, value: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise GeometryError(f"{name} must be a positive number, got {value!r}") from exc
    if not math.isfinite(v) or v <= 0:
        raise GeometryError(f"{name} must be a positive finite number, got {value}")
    return v


# --------------------------------------------------------------------------------------------
# Free regions
# --------------------------------------------------------------------------------------------
class Polytope:
    """A bounded convex free region ``B = {x : A x <= b}`` with nonempty interior.

    Rows are normalized on construction so that ``b_i - a_i^T x`` is the Euclidean distance of
    ``x`` to face ``i`` (positive inside); that makes margins and clearances metres.
    """

    __slots__ = ("A", "b", "_vertices")

    def __init__(self, A: np.ndarray, b: np.ndarray):
        A = _as_matrix("Polytope A", A)
        if A.shape[1] not in (2, 3):
            raise GeometryError(f"Polytope A must have shape (m, 2) (planar) or (m, 3) (3D), got {A.shape}")
        try:
            b = np.asarray(b, dtype=float).reshape(-1)
        except (TypeError, ValueError) as exc:
            raise GeometryError("Polytope b must be a numeric vector") from exc
        if b.shape[0] != A.shape[0]:
            raise GeometryError(f"Polytope b has {b.shape[0]} entries for {A.shape[0]} rows of A")
        if not np.all(np.isfinite(b)):
            raise GeometryError("Polytope b contains NaN or inf")
        A, b = _normalize_halfplanes(A, b, "region")
        if A.shape[1] == 2:
            _check_bounded(A, "region")
            self._vertices = halfplane_vertices(A, b, "region")
        else:
            from .geometry3d import check_polyhedron  # local import: geometry3d builds on this module

            self._vertices = check_polyhedron(A, b, "region")
        self.A, self.b = A, b
        self.A.setflags(write=False)
        self.b.setflags(write=False)

    @classmethod
    def _trusted(cls, A: np.ndarray, b: np.ndarray) -> Polytope:
        """A region from data its producer guarantees: unit rows, finite, bounded, with nonempty
        interior (e.g. a free region certified to contain a robot). Skips the checks of
        ``__init__``; the vertices are computed when first asked for."""
        self = object.__new__(cls)
        self.A, self.b, self._vertices = A, b, None
        self.A.setflags(write=False)
        self.b.setflags(write=False)
        return self

    @property
    def n_faces(self) -> int:
        return self.A.shape[0]

    @property
    def dim(self) -> int:
        """2 for a planar region, 3 for a polyhedron."""
        return self.A.shape[1]

    @property
    def vertices(self) -> np.ndarray:
        if self._vertices is None:
            if self.dim == 2:
                self._vertices = halfplane_vertices(self.A, self.b, "region")
            else:
                from .geometry3d import check_polyhedron

                self._vertices = check_polyhedron(self.A, self.b, "region")
        return self._vertices

    @classmethod
    def from_vertices(cls, vertices: np.ndarray) -> Polytope:
        """The convex polygon (boundary order) or polyhedron (``(n, 3)``) with these vertices."""
        V = np.asarray(vertices, dtype=float)
        if V.ndim == 2 and V.shape[1] == 3:
            from .geometry3d import Polyhedron

            poly = Polyhedron(V)
        else:
            poly = Polygon(vertices)
        return cls(poly.normals, poly.offsets)

    def contains(self, points: np.ndarray, tol: float = 0.0) -> np.ndarray:
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        return np.all(pts @ self.A.T <= self.b + tol, axis=1)

    def shrink(self, margin: float) -> Polytope:
        """``{x : A x <= b - margin}`` (raises if nothing is left)."""
        return Polytope(self.A, self.b - float(margin))

    def transform(self, pose) -> Polytope:
        """This region, given in frame ``{f}``, expressed in the frame of ``pose`` (a pose in ``{f}``:
        a :class:`Pose2D` for a planar region, a :class:`~sos_safety.Pose3D` in 3D)."""
        R, p = pose.rotation, pose.translation
        if R.shape[0] != self.dim:
            raise InputError(f"a {R.shape[0]}D pose cannot move a {self.dim}D region")
        return Polytope._trusted(self.A @ R, self.b - self.A @ p)  # a rigid motion keeps it valid

    def __eq__(self, other: object) -> bool:
        """Same normalized faces in the same order (exact comparison)."""
        if not isinstance(other, Polytope):
            return NotImplemented
        return bool(np.array_equal(self.A, other.A) and np.array_equal(self.b, other.b))

    __hash__ = None

    def __repr__(self) -> str:
        return f"Polytope(n_faces={self.n_faces}, dim={self.dim})"
