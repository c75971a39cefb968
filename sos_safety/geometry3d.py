"""Robot shapes, free polyhedra and poses in 3D (the paper's general case, Sec. II).

Everything is expressed in the body frame ``{b}`` at time ``t`` (x forward, y left, z up).

* A robot shape ``A = {x in R^3 : f_j(x) >= 0}``: :class:`Box`, a convex :class:`Polyhedron`
  (``f_j`` affine), an :class:`Ellipsoid` (one quadratic) or a general
  :class:`SemialgebraicSet3D` (any polynomials in three variables).
* A free region ``B = {x : A x <= b}`` with ``A`` of shape ``(m, 3)``: the same
  :class:`~sos_safety.Polytope` class as in the plane, its dimension read off ``A``.
* :class:`Pose3D`: ``(R, p)`` in SE(3).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import cached_property

import numpy as np
from scipy.optimize import linprog
from scipy.spatial import ConvexHull, HalfspaceIntersection, QhullError

from .exceptions import GeometryError, InputError
from .geometry import AffineFaces, Pose2D, Shape, _as_matrix, _normalize_halfplanes, _positive
from .polynomials import Polynomial

#: Relative tolerance below which a polyhedron's volume or inradius counts as zero.
_DEGENERATE_TOL = 1e-9


# --------------------------------------------------------------------------------------------
# Poses
# --------------------------------------------------------------------------------------------
class Pose3D:
    """A pose ``(R, p)`` in SE(3): the frame ``{b'}`` expressed in a parent frame ``{b}``.

    A point ``q`` given in ``{b'}`` is ``R q + p`` in ``{b}``. ``rotation`` must be a rotation
    matrix to 1e-6 (it is re-orthonormalized to machine precision on construction).
    """

    __slots__ = ("position", "rotation")

    def __init__(self, position: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0), rotation: np.ndarray | None = None):
        p = _finite_array("Pose3D position", position, (3,))
        R = np.eye(3) if rotation is None else _finite_array("Pose3D rotation", rotation, (3, 3))
        err = float(np.abs(R.T @ R - np.eye(3)).max())
        if err > 1e-6 or np.linalg.det(R) <= 0:
            raise InputError(
                f"Pose3D rotation must be a rotation matrix (|R^T R - I| = {err:.2e}, det = {np.linalg.det(R):.3g})"
            )
        U, _, Vt = np.linalg.svd(R)
        R = U @ Vt
        p.setflags(write=False)
        R.setflags(write=False)
        object.__setattr__(self, "position", p)
        object.__setattr__(self, "rotation", R)

    def __setattr__(self, name, value):
        raise AttributeError("Pose3D is immutable")

    def __getstate__(self) -> tuple[np.ndarray, np.ndarray]:
        return self.position, self.rotation

    def __setstate__(self, state: tuple[np.ndarray, np.ndarray]) -> None:
        # Unpickled as saved, bit for bit (no second orthonormalization).
        for name, value in zip(("position", "rotation"), state, strict=True):
            value = np.array(value, dtype=float)
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    def __eq__(self, other: object) -> bool:
        """The same position and rotation, exactly."""
        if not isinstance(other, Pose3D):
            return NotImplemented
        return bool(np.array_equal(self.position, other.position) and np.array_equal(self.rotation, other.rotation))

    def __hash__(self) -> int:
        return hash(((self.position + 0.0).tobytes(), (self.rotation + 0.0).tobytes()))  # + 0.0: -0.0 to 0.0

    @classmethod
    def from_matrix(cls, T: np.ndarray) -> Pose3D:
        """From a 4x4 homogeneous transform."""
        T = _finite_array("Pose3D transform", T, (4, 4))
        if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0]):
            raise InputError("the last row of a homogeneous transform must be (0, 0, 0, 1)")
        return cls(T[:3, 3], T[:3, :3])

    @classmethod
    def from_pose2d(cls, pose: Pose2D, z: float = 0.0) -> Pose3D:
        """The planar pose as a rotation about z at height ``z``."""
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        return cls((pose.x, pose.y, z), np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]))

    @classmethod
    def coerce(cls, value: object, what: str = "pose") -> Pose3D:
        """Accept a :class:`Pose3D` or a 4x4 transform, with a clear error otherwise."""
        if isinstance(value, Pose3D):
            return value
        if isinstance(value, Pose2D):
            raise InputError(f"{what} is a planar Pose2D but the robot is 3D: use Pose3D (or Pose3D.from_pose2d)")
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            arr = None
        if arr is None or arr.shape != (4, 4):
            raise InputError(f"{what} must be a Pose3D or a 4x4 homogeneous transform, got {value!r}")
        return cls.from_matrix(arr)

    @property
    def translation(self) -> np.ndarray:
        return self.position

    def as_matrix(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.rotation, self.position
        return T

    def compose(self, other: Pose3D) -> Pose3D:
        """``self * other``: ``other`` given in this pose's frame, returned in the parent frame."""
        return Pose3D(self.rotation @ other.position + self.position, self.rotation @ other.rotation)

    def inverse(self) -> Pose3D:
        return Pose3D(-self.rotation.T @ self.position, self.rotation.T)

    def relative_to(self, frame: Pose3D) -> Pose3D:
        """This pose expressed in ``frame`` (both given in the same parent frame)."""
        return frame.inverse().compose(self)

    def transform(self, points: np.ndarray) -> np.ndarray:
        """Map points ``(N, 3)`` from this pose's frame to the parent frame."""
        return np.asarray(points, dtype=float) @ self.rotation.T + self.position

    def __repr__(self) -> str:
        return f"Pose3D(position={self.position.tolist()}, rotation={self.rotation.round(6).tolist()})"


def _finite_array(name: str, value: object, shape: tuple[int, ...]) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be numeric with shape {shape}") from exc
    if arr.shape != shape:
        raise InputError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} contains NaN or inf")
    return arr


# --------------------------------------------------------------------------------------------
# Half-spaces in 3D
# --------------------------------------------------------------------------------------------
def chebyshev_ball(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, float] | None:
    """Centre and radius of the largest ball in ``{A x <= b}`` (unit rows), or ``None`` when the
    LP is unbounded (the region is unbounded) or infeasible."""
    n = A.shape[1]
    c = np.zeros(n + 1)
    c[-1] = -1.0
    res = linprog(c, A_ub=np.hstack([A, np.ones((A.shape[0], 1))]), b_ub=b, bounds=[(None, None)] * n + [(0, None)])
    if res.status != 0:
        return None
    return res.x[:n], float(res.x[-1])


def check_polyhedron(A: np.ndarray, b: np.ndarray, what: str) -> np.ndarray:
    """Validate ``{A x <= b}`` in R^3 (unit rows) as bounded with nonempty interior and return its
    vertices; raises :class:`GeometryError` naming the problem otherwise."""
    if A.shape[0] < 4:
        raise GeometryError(f"{what} is unbounded: a polyhedron needs at least 4 faces, got {A.shape[0]}")
    # Bounded iff the origin is strictly inside the convex hull of the unit normals.
    try:
        hull = ConvexHull(A)
        bounded = bool(np.all(hull.equations[:, 3] < -1e-9))
    except QhullError:  # coplanar normals leave a whole direction free
        bounded = False
    if not bounded:
        raise GeometryError(f"{what} is unbounded: the face normals must surround the origin in 3D")
    ball = chebyshev_ball(A, b)
    scale = 1.0 + float(np.abs(b).max())
    if ball is None or ball[1] <= _DEGENERATE_TOL * scale:
        raise GeometryError(f"{what} is empty or degenerate (A x <= b has no interior)")
    centre = ball[0]
    hs = HalfspaceIntersection(np.hstack([A, -b[:, None]]), centre)
    V = hs.intersections
    # Several planes through one vertex give repeated intersections.
    _, keep = np.unique(np.round(V / (1e-9 * scale)), axis=0, return_index=True)
    return V[np.sort(keep)]


def _hull_faces(V: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray, ConvexHull]:
    """Unit outward normals ``g_j`` and offsets ``h_j`` of the distinct faces of ``conv V``."""
    scale = max(1.0, float(np.abs(V).max()))
    try:
        hull = ConvexHull(V)
    except QhullError as exc:
        raise GeometryError(f"{what} is degenerate: the points are coplanar or too few (zero volume)") from exc
    if hull.volume <= _DEGENERATE_TOL * scale**3:
        raise GeometryError(f"{what} is degenerate: zero volume")
    eq = hull.equations  # g^T x + c <= 0 inside, g unit; qhull splits faces into triangles
    _, first = np.unique(np.round(eq / 1e-9), axis=0, return_index=True)
    eq = eq[np.sort(first)]
    return eq[:, :3].copy(), -eq[:, 3].copy(), hull


# --------------------------------------------------------------------------------------------
# Robot shapes
# --------------------------------------------------------------------------------------------
class Shape3D(Shape):
    """A compact robot shape ``A = {x in R^3 : f_j(x) >= 0}`` in the body frame (see
    :class:`~sos_safety.Shape`; here the ``f_j`` are polynomials in three variables and
    :meth:`boundary` returns points on the surface)."""

    dim = 3

    def boundary(self, n: int = 2048) -> np.ndarray:
        """``(n, 3)`` points on the surface (for drawing and sampling)."""
        raise NotImplementedError  # pragma: no cover - every concrete shape overrides it


class Polyhedron(AffineFaces, Shape3D):
    """A convex polyhedron: the convex hull of ``vertices`` ``(n, 3)``, every one a true vertex.

    As a semialgebraic set ``{x : h_j - g_j^T x >= 0}`` with one affine ``f_j`` per face, and
    constant SOS multipliers: for affine data that certificate is Farkas' lemma, so it is exact.
    """

    def __init__(self, vertices: np.ndarray | Sequence[Sequence[float]]):
        V = _as_matrix("Polyhedron vertices", vertices, cols=3)
        if V.shape[0] < 4:
            raise GeometryError(f"a polyhedron needs at least 4 vertices, got {V.shape[0]}")
        g, h, hull = _hull_faces(V, "polyhedron")
        inner = sorted(set(range(V.shape[0])) - set(hull.vertices.tolist()))
        if inner:
            raise GeometryError(
                f"polyhedron vertex {inner[0]} {V[inner[0]].tolist()} lies inside the convex hull of the others "
                "(give only the vertices of a convex polyhedron)"
            )
        self.vertices = V
        self.normals, self.offsets = g, h

    @classmethod
    def from_halfspaces(cls, G: np.ndarray, h: np.ndarray) -> Polyhedron:
        """The polyhedron ``{x : G x <= h}`` (must be bounded with nonempty interior)."""
        G = _as_matrix("Polyhedron half-space matrix", G, cols=3)
        h = np.asarray(h, dtype=float).reshape(-1)
        if h.shape[0] != G.shape[0] or not np.all(np.isfinite(h)):
            raise GeometryError("Polyhedron half-space offsets must be finite with one per row")
        G, h = _normalize_halfplanes(G, h, "polyhedron")
        return cls(check_polyhedron(G, h, "polyhedron"))

    def boundary(self, n: int = 2048) -> np.ndarray:
        return self.vertices.copy()

    def __repr__(self) -> str:
        return f"Polyhedron({self.vertices.shape[0]} vertices, {self.offsets.size} faces)"


def prism(vertices: np.ndarray | Sequence[Sequence[float]], height: float) -> Polyhedron:
    """The convex polygon ``vertices`` ``(n, 2)`` extruded along z, ``|z| <= height / 2``."""
    V = _as_matrix("prism vertices", vertices, cols=2)
    h = _positive("height", height) / 2.0
    return Polyhedron(np.vstack([np.column_stack([V, np.full(len(V), z)]) for z in (h, -h)]))


class Box(Polyhedron):
    """An axis-aligned box centred on the body origin, ``size = (length, width, height)``."""

    def __init__(self, size: Sequence[float] = (0.6, 0.3, 0.2)):
        try:
            L, W, H = (float(s) for s in size)
        except (TypeError, ValueError) as exc:
            raise GeometryError(f"Box size must be three numbers, got {size!r}") from exc
        self.size = (_positive("size[0]", L), _positive("size[1]", W), _positive("size[2]", H))
        half = np.array(self.size) / 2.0
        corners = np.array([[sx, sy, sz] for sx in (1, -1) for sy in (1, -1) for sz in (1, -1)], dtype=float)
        super().__init__(corners * half)

    def __repr__(self) -> str:
        return f"Box(size={self.size})"


class Ellipsoid(Shape3D):
    """Axis-aligned ellipsoid ``{x : 1 - sum_i x_i^2 / a_i^2 >= 0}`` centred on the origin.

    Multipliers: a degree-2 SOS ``sigma_0`` and a constant ``sigma_1``, exact by the S-lemma.
    """

    def __init__(self, semi_axes: Sequence[float] = (0.3, 0.2, 0.1)):
        try:
            a = tuple(float(s) for s in semi_axes)
        except (TypeError, ValueError) as exc:
            raise GeometryError(f"Ellipsoid semi_axes must be three numbers, got {semi_axes!r}") from exc
        if len(a) != 3:
            raise GeometryError(f"Ellipsoid semi_axes must be three numbers, got {len(a)}")
        self.semi_axes = tuple(_positive(f"semi_axes[{i}]", s) for i, s in enumerate(a))

    @cached_property
    def polynomials(self) -> tuple[Polynomial, ...]:
        a, b, c = self.semi_axes
        return (Polynomial({(0, 0, 0): 1.0, (2, 0, 0): -(a**-2), (0, 2, 0): -(b**-2), (0, 0, 2): -(c**-2)}),)

    @property
    def multiplier_half_degrees(self) -> tuple[int, ...]:
        return (1, 0)

    @property
    def radius(self) -> float:
        return max(self.semi_axes)

    def support(self, directions: np.ndarray) -> np.ndarray:
        d = np.asarray(directions)
        return np.sqrt(((np.asarray(self.semi_axes) * d) ** 2).sum(axis=-1))

    def boundary(self, n: int = 2048) -> np.ndarray:
        return fibonacci_sphere(n) * np.asarray(self.semi_axes)

    def __repr__(self) -> str:
        return f"Ellipsoid(semi_axes={self.semi_axes})"


class EllipticCylinder(Shape3D):
    """The ellipse ``x^2/a^2 + y^2/b^2 <= 1`` extruded along z, ``|z| <= height / 2``.

    ``f = (1 - x^2/a^2 - y^2/b^2, height^2/4 - z^2)`` with a degree-2 ``sigma_0`` and constant
    ``sigma_1, sigma_2``: the certificate of ``gamma - d^T x`` splits into the ellipse's (exact by
    the S-lemma) plus the segment's (exact), so ``h_QM`` is the support function
    ``sqrt(a^2 d_x^2 + b^2 d_y^2) + height |d_z| / 2``.
    """

    def __init__(self, semi_axes: Sequence[float] = (0.3, 0.15), height: float = 0.2):
        try:
            a, b = (float(s) for s in semi_axes)
        except (TypeError, ValueError) as exc:
            raise GeometryError(f"EllipticCylinder semi_axes must be two numbers, got {semi_axes!r}") from exc
        self.semi_axes = (_positive("semi_axes[0]", a), _positive("semi_axes[1]", b))
        self.height = _positive("height", height)

    @cached_property
    def polynomials(self) -> tuple[Polynomial, ...]:
        a, b = self.semi_axes
        return (
            Polynomial({(0, 0, 0): 1.0, (2, 0, 0): -(a**-2), (0, 2, 0): -(b**-2)}),
            Polynomial({(0, 0, 0): self.height**2 / 4.0, (0, 0, 2): -1.0}),
        )

    @property
    def multiplier_half_degrees(self) -> tuple[int, ...]:
        return (1, 0, 0)

    @property
    def radius(self) -> float:
        return math.hypot(max(self.semi_axes), self.height / 2.0)

    def support(self, directions: np.ndarray) -> np.ndarray:
        d = np.asarray(directions)
        a, b = self.semi_axes
        return np.sqrt((a * d[..., 0]) ** 2 + (b * d[..., 1]) ** 2) + 0.5 * self.height * np.abs(d[..., 2])

    def boundary(self, n: int = 2048) -> np.ndarray:
        k = max(8, int(math.sqrt(n)))
        t = np.linspace(0.0, 2.0 * math.pi, k, endpoint=False)
        ring = np.stack([self.semi_axes[0] * np.cos(t), self.semi_axes[1] * np.sin(t)], axis=1)
        zs = np.linspace(-self.height / 2.0, self.height / 2.0, max(2, n // k))
        return np.vstack([np.column_stack([ring, np.full(k, z)]) for z in zs])

    def __repr__(self) -> str:
        return f"EllipticCylinder(semi_axes={self.semi_axes}, height={self.height})"


class SemialgebraicSet3D(Shape3D):
    """A general compact shape ``{x in R^3 : f_j(x) >= 0}`` given by polynomial inequalities.

    Args:
        polynomials: the ``f_j`` (:class:`Polynomial` in three variables).
        order: relaxation order ``k`` of the quadratic module (default the lowest,
            ``ceil(max_j deg f_j / 2)``).
        interior_point: a point with every ``f_j > 0``; the set must be star-shaped about it
            (true for convex sets), which the surface sampling of :func:`sos_safety.certify`
            relies on.

    The certificates use the SOS bound ``h_QM(d) = min {gamma : gamma - d^T x in QM_2k[f]}``;
    the circumradius is the SOS bound of ``|x|^2``, so a set that is not certifiably bounded at
    this order is rejected (add a redundant ball constraint).
    """

    def __init__(
        self,
        polynomials: Sequence[Polynomial],
        order: int | None = None,
        interior_point: Sequence[float] = (0.0, 0.0, 0.0),
    ):
        polys = tuple(polynomials)
        if not polys or not all(isinstance(p, Polynomial) and p.n_vars == 3 for p in polys):
            raise GeometryError("SemialgebraicSet3D needs a non-empty list of Polynomial in 3 variables")
        max_deg = max(p.degree for p in polys)
        k = math.ceil(max_deg / 2) if order is None else int(order)
        if 2 * k < max_deg:
            raise GeometryError(f"relaxation order {k} is below ceil(max deg f / 2) = {math.ceil(max_deg / 2)}")
        x0 = np.asarray(interior_point, dtype=float)
        if x0.shape != (3,) or not np.all(np.isfinite(x0)):
            raise GeometryError("interior_point must be three finite numbers")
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

        r2 = sos_upper_bounds(self, [Polynomial({(2, 0, 0): 1.0, (0, 2, 0): 1.0, (0, 0, 2): 1.0})])[0]
        if not np.isfinite(r2):
            raise GeometryError(
                "the set is not certifiably bounded at this order: add a redundant ball "
                "constraint r^2 - |x|^2 >= 0 or raise `order`"
            )
        self._radius = math.sqrt(max(r2, 0.0))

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
        return self.boundary(8192)

    def boundary(self, n: int = 2048) -> np.ndarray:
        """Surface points on ``n`` Fibonacci rays from ``interior_point`` (bisection)."""
        d = fibonacci_sphere(n)
        lo = np.zeros(n)
        hi = np.full(n, 2.0 * self.radius + float(np.linalg.norm(self.interior_point)) + 1e-9)
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            inside = self.contains(self.interior_point + mid[:, None] * d)
            lo = np.where(inside, mid, lo)
            hi = np.where(inside, hi, mid)
        return self.interior_point + lo[:, None] * d

    def __repr__(self) -> str:
        return f"SemialgebraicSet3D({list(self._polys)}, order={self.order})"


def fibonacci_sphere(n: int) -> np.ndarray:
    """``n`` nearly uniform unit vectors (the Fibonacci lattice)."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = math.pi * (3.0 - math.sqrt(5.0)) * k
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
