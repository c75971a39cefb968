"""The geometry-aware safe-twist controller (paper Sec. III), planar and 3D.

Problem (paper eq. add_safety_condition_qm), in the body frame at time t:

    min_{u = (w, v_hat)}  J(u) = e_p^T Q_p e_p + e_R^T Q_R e_R
    s.t.  c_{B_i}(u)^T [x]_1 in QM_2k[f_A]   for every face i of the free region
          w^2 (w^2 - 1) = 0,  |v_hat|^2 <= v_limit^2

with ``e_p = p(u) - p_r`` and ``e_R = vec R(u) - vec R_r``. Methods (``ControllerConfig.method``):

* ``"branch"``: the exact decomposition over ``w in {-1, 0, 1}`` (:mod:`sos_safety.branches`);
* ``"moment"``: the paper's moment relaxation (eq. mom_relx, :mod:`sos_safety.moment_relaxation`),
  the command read off its own moments as below;
* ``"auto"`` (default): the fastest exact one, ``"branch"``.

How ``"moment"`` turns the optimal moments ``y*`` into a command (``Solution.extras["extraction"]``):

* ``localize_branches=True``: for each branch ``w_b in {0, 1, -1}`` with mass
  ``L_y(ell_b) > moment_relaxation.BRANCH_MASS_TOL``, the localized moment matrix
  ``M_b = L_y(ell_b [u]_d [u]_d^T) / L_y(ell_b)`` (``d = l - 1``) gets the flat-truncation test
  (``rank M_b`` against the rank of its order ``d - 1`` block, ``rank_tol``), and its first row
  gives the atom ``(w_b, v_hat_b)``, the branch's conditional mean. Flat of rank one
  (``"localized_atom"``): the branch's measure is the point mass there. Not flat
  (``"localized_mean"``): the conditional mean is still a candidate, because the localized
  certificates are affine in the branch's first moments (they hold at the mean) and ``J`` is
  convex in ``v_hat`` on a branch (Jensen: ``J(w_b, v_hat_b) <= L_y(ell_b J) / L_y(ell_b)``, so
  the best mean never costs more than the bound); it is only a candidate, judged by the bound.
  Each candidate is projected onto the relaxation's own certificates for its ``w``
  (:meth:`MomentProgram.point_constraints`, the exact 2-D QP) and the cheapest one is returned.
* ``localize_branches=False`` (the paper as written): the global flat-truncation test on
  ``M_l[y*]`` and ``M_{l-1}[y*]``; rank one (``"global_atom"``): ``u* = L_y(u)`` rounded onto
  ``G`` and projected as above; otherwise (``"paper_fallback"``) ``u*`` is normalized into ``G``
  and ``v_hat`` scaled to the largest fraction the certificates allow (then ``w = 0``).

The status is ``"optimal"`` only when the returned command's cost meets the relaxation's lower
bound, ``J(u) - J_{k,l} <= optimality_tolerance(J_{k,l})`` (a certificate of global optimality:
the command is feasible and ``J_{k,l} <= J_k``), whatever the extraction; otherwise
``"fallback"``. A failed relaxation (or no certified candidate) gives ``"stopped"``.

A 3D robot (:class:`~sos_safety.Box`, :class:`~sos_safety.Polyhedron`,
:class:`~sos_safety.Ellipsoid`, :class:`~sos_safety.SemialgebraicSet3D`) selects the SE(3) problem
of :mod:`sos_safety.spatial` (twist in R^6, ``Q_p`` 3x3, ``Q_R`` 9x9): ``"auto"`` there is the
six-variable moment relaxation with polishing, or, with ``motion="planar"``, the exact
enumeration of the restricted screw variety.

Every command is re-checked by :func:`sos_safety.certify` before it is returned; a command that
fails the check is never returned as safe: the controller stops (zero twist) instead.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

import numba
import numpy as np

from .branches import _T_MEND, _T_QP, _T_QR, FEASIBILITY_SHRINK, ScrewBranches, _branches_one
from .certificates import support_evaluator
from .certify import (
    Certificate,
    _face_slacks_min,
    _n_faces,
    _twist_margin,
    certify,
    certify_screw_motion,
    certify_screw_motions,
    certify_twist,
    check_dimensions,
    check_table,
    planar_method,
    planar_slacks,
)
from .exceptions import ConfigError, GeometryError, InputError
from .geometry import Polytope, Pose2D, Shape
from .geometry3d import Pose3D
from .kinematics import SCREW_W_VALUES, screw_pose, screw_to_twist
from .kinematics3d import screw_pose3, screw_to_twist3
from .moment_relaxation import MomentProgram, MomentSolution, lowest_order
from .program import ACCEPTED_STATUSES
from .qp2d import RO1, RO2, RO3, W1, W2, _njit, drop_stale_caches, solve_qp2

logger = logging.getLogger(__name__)

METHODS = ("auto", "branch", "moment")
MOTIONS = ("spatial", "planar")
#: Statuses of :class:`Solution`.
STATUSES = ("optimal", "fallback", "stopped", "unsafe_start")

#: ``method="moment"`` reports ``"optimal"`` only when the cost of the returned command meets the
#: relaxation bound, ``J(u) - J_{k,l} <= OPTIMALITY_TOL_ABS + OPTIMALITY_TOL_REL * |J_{k,l}|``.
#: Why 1e-6: Clarabel stops at gap and feasibility tolerances of 1e-8, and on the benchmark
#: scenarios (costs 0.01-10) its bound is off the exact optimum (the branch path) by up to
#: ~2.5e-7 relative, in either direction; projecting the iterate onto its active faces (moves of
#: ~1e-8 to 1e-6 in ``v_hat``) changes ``J`` by less. A tolerance a few times the bound's own
#: error keeps true optima "optimal" without calling a visibly worse command optimal.
OPTIMALITY_TOL_ABS = 1e-6
OPTIMALITY_TOL_REL = 1e-6


def optimality_tolerance(bound: float) -> float:
    """How far above the relaxation bound a command's cost may be and still be ``"optimal"``."""
    return OPTIMALITY_TOL_ABS + OPTIMALITY_TOL_REL * abs(bound)


def _trusted(cls, fields: dict):
    """An instance of the frozen dataclass ``cls`` (no ``__slots__``) whose fields are the dict
    ``fields`` (every field, by name), without running ``__init__``: for results that are computed,
    finite and of the field types already (the fast path's), where ``__init__`` would only set each
    field by ``object.__setattr__`` (and ``Pose2D`` re-check that its numbers are finite)."""
    obj = object.__new__(cls)
    object.__setattr__(obj, "__dict__", fields)
    return obj


def _psd_matrix(name: str, value: object, sizes: tuple[int, ...]) -> np.ndarray:
    try:
        M = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{name} must be a numeric matrix of size {' or '.join(f'{n}x{n}' for n in sizes)}") from exc
    if M.ndim != 2 or M.shape[0] != M.shape[1] or M.shape[0] not in sizes:
        want = " or ".join(f"({n}, {n})" for n in sizes)
        raise ConfigError(f"{name} must have shape {want}, got {M.shape}")
    if not np.all(np.isfinite(M)):
        raise ConfigError(f"{name} contains NaN or inf")
    if not np.allclose(M, M.T, atol=1e-12 * max(1.0, np.abs(M).max())):
        raise ConfigError(f"{name} must be symmetric")
    M = 0.5 * (M + M.T)
    if np.linalg.eigvalsh(M).min() < -1e-12 * max(1.0, np.abs(M).max()):
        raise ConfigError(f"{name} must be positive semidefinite")
    M.setflags(write=False)
    return M


@dataclass(frozen=True, eq=False)
class ControllerConfig:
    """Settings of :class:`SafeTwistController`.

    Attributes:
        dt: control period ``Delta t`` in seconds.
        omega_max: yaw rate of rotating commands, rad/s; ``theta = omega_max * dt``.
        v_max: largest linear speed, m/s; ``v_limit = v_max / omega_max``.
        Q_p: PSD weight of the position error: 2x2 for planar robots (paper: diag(5, 2)), 3x3
            for 3D robots (:meth:`spatial` defaults to diag(5, 2, 2)).
        Q_R: PSD weight of the error of column-major ``vec R``: 4x4 planar, 9x9 in 3D (0.1 I).
        method: ``"auto"``, ``"branch"`` or ``"moment"`` (see the module docstring).
        moment_order: relaxation order ``l`` of the moment method (default ``l_0``).
        reduce_radical: moment method works modulo ``w^3 = w`` (smaller and equivalent).
        localize_branches: moment method imposes each face certificate on each screw branch,
            ``L_y(ell_b(w) c_{B_i}) in QM`` with ``ell_b`` the 0/1 indicator polynomials of
            ``w in {-1, 0, 1}``, plus ``ell_b``-localizing matrices. These constraints are valid
            on ``G``, so the relaxation stays a relaxation, and they make it exact: the
            per-branch conditional means are feasible and, ``J`` being convex in ``v_hat`` on each
            branch, no mixture beats the best of them. The command is then read per branch from
            the localized moment matrix ``L_y(ell_b [u] [u]^T) / L_y(ell_b)`` (flat-truncation
            test, atom from its first moments; see the module docstring) and is ``"optimal"``
            when its cost meets the bound (all 2500 solves of
            ``scripts/bench_moment_extraction.py``). With ``False`` only the average over
            branches is certified (the paper's eq. mom_relx as written), which is loose when the
            optimum mixes branches: the global moment matrix is then not of rank one and the
            paper's fallback gives a certified ``"fallback"`` command (20-25 % of the benchmark
            solves). In 3D the face certificates are multiplied by ``z z^T``,
            ``z = (1, omega_hat)`` (tighter), or imposed alone with ``False`` (a smaller
            program, optimality certified less often).
        margin: clearance in metres demanded from every face, on top of containment.
        certify_sweep: certify the whole motion from t to t + dt, not only the pose at t + dt
            (the paper's check). Each robot point moves on a circular arc (a helix in 3D); the
            certificate adds the arc bound of :func:`sos_safety.certify.sweep_margin` at
            ``sweep_substeps`` poses. In 3D the end pose alone carries it (``sweep_substeps``
            must be 1): the program demands the bound at ``|v_hat| = v_limit`` from every face on
            top of ``margin`` (also for translations, which need none: a few millimetres of
            conservatism). Off by default so that the default solves the paper's problem exactly.
        sweep_substeps: number of poses along the step at which containment is imposed.
        rank_tol: relative eigenvalue threshold of the numerical rank (flat truncation of the
            global and of the localized moment matrices).
        motion: 3D robots only: ``"spatial"`` (any twist in R^6) or ``"planar"`` (``omega_hat``
            along z and ``v_z = 0``: a ground robot with a 3D body in a 3D free polyhedron).
    """

    dt: float = 0.1
    omega_max: float = 1.0
    v_max: float = 0.5
    Q_p: np.ndarray = field(default_factory=lambda: np.diag([5.0, 2.0]))
    Q_R: np.ndarray = field(default_factory=lambda: 0.1 * np.eye(4))
    method: str = "auto"
    moment_order: int | None = None
    reduce_radical: bool = True
    localize_branches: bool = True
    margin: float = 0.0
    certify_sweep: bool = False
    sweep_substeps: int = 1
    rank_tol: float = 1e-4
    motion: str = "spatial"

    @classmethod
    def spatial(cls, **kwargs) -> ControllerConfig:
        """Defaults for a 3D robot: ``Q_p = diag(5, 2, 2)``, ``Q_R = 0.1 I_9``."""
        kwargs.setdefault("Q_p", np.diag([5.0, 2.0, 2.0]))
        kwargs.setdefault("Q_R", 0.1 * np.eye(9))
        return cls(**kwargs)

    def __post_init__(self) -> None:
        for name in ("dt", "omega_max", "v_max"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value) or value <= 0:
                raise ConfigError(f"ControllerConfig.{name} must be a positive finite number, got {value!r}")
        if self.omega_max * self.dt >= math.pi:
            raise ConfigError(
                "ControllerConfig: omega_max * dt must be below pi (one step turns less than half a turn)"
            )
        object.__setattr__(self, "Q_p", _psd_matrix("ControllerConfig.Q_p", self.Q_p, (2, 3)))
        n = self.Q_p.shape[0]
        object.__setattr__(self, "Q_R", _psd_matrix("ControllerConfig.Q_R", self.Q_R, (4, 9)))
        if self.Q_R.shape[0] != n * n:
            raise ConfigError(
                f"ControllerConfig: Q_p is {n}x{n} ({'planar' if n == 2 else '3D'}) so Q_R must have shape "
                f"({n * n}, {n * n}) (vec R of a {n}x{n} rotation), got {self.Q_R.shape}"
            )
        if self.motion not in MOTIONS:
            raise ConfigError(f"ControllerConfig.motion must be one of {MOTIONS}, got {self.motion!r}")
        if n == 3 and self.certify_sweep and self.sweep_substeps != 1:
            raise ConfigError(
                "ControllerConfig: in 3D the sweep is certified from the end pose alone (sweep_substeps=1): "
                f"got sweep_substeps={self.sweep_substeps}"
            )
        if self.method not in METHODS:
            raise ConfigError(f"ControllerConfig.method must be one of {METHODS}, got {self.method!r}")
        l0 = lowest_order(self.reduce_radical)
        if self.moment_order is not None and (not isinstance(self.moment_order, int) or self.moment_order < l0):
            raise ConfigError(f"ControllerConfig.moment_order must be an integer >= l_0 = {l0}")
        if not isinstance(self.margin, int | float) or not math.isfinite(self.margin) or self.margin < 0:
            raise ConfigError(f"ControllerConfig.margin must be a finite number >= 0, got {self.margin!r}")
        if not isinstance(self.sweep_substeps, int) or self.sweep_substeps < 1:
            raise ConfigError("ControllerConfig.sweep_substeps must be a positive integer")
        if not (0 < self.rank_tol < 1):
            raise ConfigError("ControllerConfig.rank_tol must be in (0, 1)")

    @property
    def dim(self) -> int:
        """2 for planar robots, 3 for 3D robots (read off ``Q_p``)."""
        return self.Q_p.shape[0]

    @property
    def theta(self) -> float:
        """Screw displacement ``theta = omega_max * dt``."""
        return self.omega_max * self.dt

    @property
    def v_limit(self) -> float:
        """``v_limit = v_max / omega_max``, the bound on ``|v_hat|``."""
        return self.v_max / self.omega_max


@dataclass(frozen=True, eq=False)
class Solution:
    """What :meth:`SafeTwistController.solve` returns.

    Attributes:
        twist: body twist ``(v_x, v_y, omega_z)``, m/s and rad/s; in 3D the paper's
            ``V = (omega_x, omega_y, omega_z, v_x, v_y, v_z)``.
        pose: pose reached after ``dt``, in the body frame at time t (Pose2D or Pose3D).
        cost: ``J`` at the returned command.
        certified: the independent geometric check passed (:func:`sos_safety.certify`).
        status: ``"optimal"`` (global optimum of the certified problem: exact per branch for
            ``"branch"``; for ``"moment"`` the cost meets the relaxation bound within
            :func:`optimality_tolerance`), ``"fallback"`` (``"moment"`` only: a certified command
            whose cost does not meet the bound, e.g. the paper's normalize-and-scale recovery),
            ``"stopped"`` (zero twist, the robot is in the region now; also any solver failure)
            or ``"unsafe_start"`` (the robot is not in the region now: zero twist, ``certified``
            False).
        solve_time: wall time of :meth:`~SafeTwistController.solve`, seconds.
        w, v_hat: the screw axis ``u = (w, v_hat)``; in 3D ``w`` is ``omega_hat`` (3,), zero or
            unit, and ``v_hat`` has three entries.
        margin: certification margin in metres (distance to the nearest face).
        method: the method that produced the command.
        extras: method-specific diagnostics. ``"branch"``: ``branch_costs``. Planar
            ``"moment"``: ``relaxation_bound`` (``J_{k,l}``), ``optimality_gap`` (``cost -
            relaxation_bound``), ``optimality_tol``, ``extraction`` (``"localized_atom"``,
            ``"localized_mean"``, ``"global_atom"``, ``"paper_fallback"`` or ``"none"``),
            ``flat`` (localized: ``{w_b: bool}`` per branch with mass; otherwise the global
            test), ``flat_global``, ``rank`` and ``rank_lower`` of ``M_l``/``M_{l-1}``,
            ``branches`` (localized: mass, ranks, ``w_read``, ``polish_distance`` and cost per
            branch), ``polish_distance`` (how far the command's ``v_hat`` is from the moments'),
            ``fallback_scale``, and Clarabel's ``solver_status``, ``solver_time``,
            ``iterations``.
    """

    twist: np.ndarray
    pose: Pose2D | Pose3D
    cost: float
    certified: bool
    status: str
    solve_time: float
    w: int | np.ndarray
    v_hat: np.ndarray
    margin: float
    method: str
    extras: dict = field(default_factory=dict)

    @property
    def found(self) -> bool:
        """A moving command was found (``"optimal"`` or ``"fallback"``)."""
        return self.status in ("optimal", "fallback")


@dataclass(frozen=True, eq=False)
class BatchSolution:
    """What :meth:`SafeTwistController.solve_batch_arrays` returns: ``N`` planar solutions as
    arrays, entry ``k`` equal to the field of :class:`Solution` for scenario ``k``.

    Attributes:
        twist: ``(N, 3)`` body twists ``(v_x, v_y, omega_z)``.
        w: ``(N,)`` screw ``w`` in ``{-1, 0, 1}`` (0 where the robot stops).
        v_hat: ``(N, 2)``.
        cost: ``(N,)`` ``J`` at the returned command.
        certified: ``(N,)`` the independent check passed (for the zero twist: the start is inside).
        status: ``(N,)`` strings: ``"optimal"``, ``"stopped"`` or ``"unsafe_start"``.
        margin: ``(N,)`` certification margins, m.
        solve_time: the batch's wall time divided by ``N``, s.
    """

    twist: np.ndarray
    w: np.ndarray
    v_hat: np.ndarray
    cost: np.ndarray
    certified: np.ndarray
    status: np.ndarray
    margin: np.ndarray
    solve_time: float

    def __len__(self) -> int:
        return len(self.cost)


class _BatchCore:
    """Arrays of the vectorized planar solve (:meth:`SafeTwistController._batch_core`); entries of
    scenarios that do not move keep the zero twist and NaN costs and margins."""

    def __init__(self, n: int):
        self.error = False
        self.branch_costs = np.full((n, 3), np.inf)
        self.moving = np.zeros(n, dtype=bool)
        self.rejected = np.zeros(n, dtype=bool)
        self.check_margin = np.full(n, np.nan)
        self.w = np.zeros(n, dtype=int)
        self.v_hat = np.zeros((n, 2))
        self.twist = np.zeros((n, 3))
        self.P = np.zeros((n, 2))
        self.yaw = np.zeros(n)
        self.cost = np.full(n, np.nan)


class SafeTwistController:
    """Certified safe twist for a robot shape inside a convex free region, planar or 3D (chosen
    by the shape's dimension).

    Build once per robot and configuration (programs are compiled lazily and cached by number
    of faces), then call :meth:`solve` every control step. The planar fast path's numba kernels
    (:mod:`sos_safety.qp2d`, :mod:`sos_safety.branches`, :mod:`sos_safety.certify` and the one
    call per solve of this module, :func:`_solve_one_kernel`) are compiled when the package is
    imported (or loaded from numba's on-disk cache), so no control step waits for the compiler.
    """

    def __init__(self, robot: Shape, config: ControllerConfig | None = None):
        if not isinstance(robot, Shape):
            raise GeometryError(
                f"robot must be a sos_safety shape (Polygon, Ellipse, Box, Ellipsoid, ...), got {type(robot).__name__}"
            )
        if config is None:
            config = ControllerConfig() if robot.dim == 2 else ControllerConfig.spatial()
        if not isinstance(config, ControllerConfig):
            raise ConfigError(f"config must be a ControllerConfig, got {type(config).__name__}")
        if config.dim != robot.dim:
            raise ConfigError(
                f"the robot is {robot.dim}D but the config's Q_p is {config.dim}x{config.dim}: "
                + (
                    "use ControllerConfig.spatial(...) or give Q_p 3x3 and Q_R 9x9"
                    if robot.dim == 3
                    else "give Q_p 2x2 and Q_R 4x4"
                )
            )
        self.robot, self.config = robot, config
        self.support = support_evaluator(robot)
        self._substeps = config.sweep_substeps if config.certify_sweep else None
        self._moment_programs: dict[int, MomentProgram] = {}
        if robot.dim == 3:
            if config.method == "branch" and config.motion == "spatial":
                raise ConfigError(
                    'method "branch" needs a finite screw variety: use "moment"/"auto" in 3D, or motion="planar"'
                )
            from .spatial import SpatialSolver  # the 3D path pulls in scipy.optimize

            self.spatial: SpatialSolver | None = SpatialSolver(robot, config, self.support)
        else:
            self.spatial = None
            self.branches = ScrewBranches(robot, config, self.support)
            self._check_method = planar_method(robot)
        # The compiled planar fast path (_solve_one_kernel): the branch method with an exact
        # support table (polygons, ellipse); other robots take the numpy path.
        self._fast = None
        if self.spatial is None and self.method == "branch" and self.branches.tables is not None:
            F = np.array([config.theta, config.omega_max, float(self._substeps or 0)])
            F.setflags(write=False)
            self._fast = (self.branches.tables, check_table(robot), F)

    @property
    def dim(self) -> int:
        return self.robot.dim

    @property
    def method(self) -> str:
        if self.dim == 3 and self.config.motion == "planar":
            return "branch" if self.config.method in ("auto", "branch") else "moment"
        if self.dim == 3:
            return "moment"
        return "branch" if self.config.method == "auto" else self.config.method

    # ------------------------------------------------------------------------------------------
    def solve(self, reference: Pose2D | Pose3D, region: Polytope) -> Solution:
        """Certified twist that tracks ``reference`` (body frame) inside ``region`` (body frame).

        Planar robots take a :class:`Pose2D` (or ``(x, y, yaw)``) and a region with ``A`` of
        shape ``(m, 2)``; 3D robots a :class:`~sos_safety.Pose3D` (or 4x4 transform) and ``A``
        of shape ``(m, 3)``. Mixing them raises :class:`InputError`.
        """
        t0 = time.perf_counter()
        if self.dim == 2:
            if not isinstance(reference, Pose2D):
                reference = Pose2D.coerce(reference, "reference")
        else:
            reference = Pose3D.coerce(reference, "reference")
        if not isinstance(region, Polytope):
            raise InputError(f"region must be a sos_safety.Polytope, got {type(region).__name__}")
        fast = self._fast
        if fast is not None:  # the compiled planar path: one call, then the Solution from its row
            A, b = region.A, region.b
            if A.shape[1] != 2:
                check_dimensions(self.robot, region)  # raises: a 3D region
            out = np.empty(_N_OUT)
            args = (reference.x, reference.y, reference.yaw, False, 0.0, out)
            if not self._retry_fast(_solve_one_kernel, A, b, *args, first=True):
                return self._solve_from(reference, region, certify(self.robot, region), t0, fast=False)
            return self._fast_solution(out.tolist(), out[_O_TWIST : _O_TWIST + 3], out[_O_V : _O_V + 2], t0)
        return self._solve_from(reference, region, certify(self.robot, region), t0)

    def _solve_from(
        self, reference, region: Polytope, start: Certificate, t0: float, fast: bool = True
    ) -> Solution:
        """:meth:`solve` after validation, given the start pose's certificate ``start`` (so that a
        caller that has already certified the start, the safety filter, does not pay it twice).
        ``fast=False``: the numpy path even where the compiled one exists (the reference)."""
        if not start.contained:
            return self._zero(reference, start, "unsafe_start", t0, {"start_margin": start.margin})
        if self.spatial is not None:
            return self._solve_spatial(reference, region, start, t0)
        if fast and self._fast is not None:  # the compiled path, with the start given
            out = np.empty(_N_OUT)
            args = (reference.x, reference.y, reference.yaw, True, start.margin, out)
            if self._retry_fast(_solve_one_kernel, region.A, region.b, *args, first=True):
                return self._fast_solution(out.tolist(), out[_O_TWIST : _O_TWIST + 3], out[_O_V : _O_V + 2], t0)
        try:
            if self.method == "branch":
                w, v, status, extras = self._solve_branch(reference, region)
            else:
                w, v, status, extras = self._solve_moment(reference, region)
        except Exception:  # never let a solver failure escape into the control loop
            logger.exception("solver raised; stopping")
            return self._zero(reference, start, "stopped", t0, {"error": "solver raised"})
        if status == "stopped":
            return self._zero(reference, start, "stopped", t0, extras)
        # One command: the scalar check (a few numpy calls) beats the batched one's fixed cost.
        cert = certify_screw_motion(self.robot, region, w, v, self.config.theta, self._substeps)
        if not cert.contained:
            logger.warning("command failed the independent check (margin %.3g m); stopping", cert.margin)
            extras["rejected_margin"] = cert.margin
            return self._zero(reference, start, "stopped", t0, extras)
        return self._make(w, v, reference, cert, status, t0, extras)

    def _retry_fast(self, kernel, A: np.ndarray, b: np.ndarray, *args, first: bool = False) -> bool:
        """Run a fast-path kernel (``first``: try the arrays as they are first) after it raised, on
        C-contiguous float64 copies of the region's arrays (another layout or dtype: its compiled
        signature takes only those). ``False`` (logged) where it raises even then: the caller
        then takes the numpy path, which stops safely if the solver fails there too."""
        T, C, F = self._fast
        if first:
            try:
                kernel(T, C, F, A, b, *args)
                return True
            except Exception:
                pass
        try:
            kernel(T, C, F, np.ascontiguousarray(A, dtype=np.float64), np.ascontiguousarray(b, dtype=np.float64), *args)
            return True
        except Exception:
            logger.exception("compiled planar fast path raised; taking the numpy path")
            return False

    def _fast_solution(self, vals: list, twist: np.ndarray, v_hat: np.ndarray, t0: float | None) -> Solution:
        """The :class:`Solution` of one output row of the fast path (``vals``: the row as floats;
        ``twist`` and ``v_hat``: arrays of its twist and ``v_hat``), built without re-validating
        what the kernel computed (:func:`_trusted`); ``t0 None``: ``solve_time`` is set later."""
        code = vals[_O_STATUS]
        if code == 2.0:
            extras = {"start_margin": vals[_O_START]}
        else:
            extras = {"branch_costs": {0: vals[_O_BRANCH], 1: vals[_O_BRANCH + 1], -1: vals[_O_BRANCH + 2]}}
            if vals[_O_REJECTED]:
                logger.warning("command failed the independent check (margin %.3g m); stopping", vals[_O_CHECK])
                extras["rejected_margin"] = vals[_O_CHECK]
        pose = _trusted(Pose2D, {"x": vals[_O_POSE], "y": vals[_O_POSE + 1], "yaw": vals[_O_POSE + 2]})
        return _trusted(
            Solution,
            {
                "twist": twist,
                "pose": pose,
                "cost": vals[_O_COST],
                "certified": code != 2.0,
                "status": _FAST_STATUSES[int(code)],
                "solve_time": 0.0 if t0 is None else time.perf_counter() - t0,
                "w": int(vals[_O_W]),
                "v_hat": v_hat,
                "margin": vals[_O_MARGIN],
                "method": "branch",
                "extras": extras,
            },
        )

    def _solve_spatial(self, reference: Pose3D, region: Polytope, start: Certificate, t0: float) -> Solution:
        try:
            w, v, status, extras = self.spatial.solve(reference, region, use_relaxation=self.method == "moment")
        except Exception:  # never let a solver failure escape into the control loop
            logger.exception("3D solver raised; stopping")
            return self._zero(reference, start, "stopped", t0, {"error": "solver raised"})
        if status == "stopped":
            return self._zero(reference, start, "stopped", t0, extras)
        cfg = self.config
        if cfg.certify_sweep:  # the whole helix, from the end pose's margin (certify_twist)
            cert = certify_twist(self.robot, region, screw_to_twist3(w, v, cfg.omega_max), cfg.dt, 1)
        else:
            cert = certify(self.robot, region, screw_pose3(w, v, cfg.theta))
        if not cert.contained:
            logger.warning("command failed the independent check (margin %.3g m); stopping", cert.margin)
            extras["rejected_margin"] = cert.margin
            return self._zero(reference, start, "stopped", t0, extras)
        return self._make(w, v, reference, cert, status, t0, extras)

    def cost(self, w, v_hat: np.ndarray, reference) -> float:
        """``J(u)`` evaluated exactly."""
        if self.dim == 3:
            pose = screw_pose3(w, v_hat, self.config.theta)
        else:
            pose = screw_pose(w, v_hat, self.config.theta)
        return self._pose_cost(pose, reference)

    def _pose_cost(self, pose: Pose2D | Pose3D, reference) -> float:
        """``J`` of a reached pose (the errors to ``reference``)."""
        e_p = pose.translation - reference.translation
        e_R = (pose.rotation - reference.rotation).reshape(-1, order="F")
        return float(e_p @ self.config.Q_p @ e_p + e_R @ self.config.Q_R @ e_R)

    # ------------------------------------------------------------------------------------------
    def solve_batch(self, references, regions) -> list[Solution]:
        """:meth:`solve` for ``N`` scenarios at once: ``references[k]`` inside ``regions[k]``.

        ``references``: a sequence of :class:`Pose2D` (or ``(x, y, yaw)``) or an ``(N, 3)`` array;
        ``regions``: a sequence of ``N`` planar :class:`Polytope`, of any face counts. Planar
        robots with the ``"branch"`` method are solved in one call: the regions are padded to the
        largest face count by repeating their last face, and one compiled pass
        (:func:`_solve_batch_kernel`, for polygons and the ellipse) computes every scenario's
        start certificate, branch programs and the independent check of its command (robots
        without an exact support table: the vectorized numpy path, :meth:`_batch_core`). Each
        returned :class:`Solution` equals :meth:`solve` on the same input (twist, cost, status,
        certified, margin, extras), except ``solve_time``, which is the batch's wall time
        divided by ``N``. 3D robots and the ``"moment"`` method are not vectorized: they loop
        over :meth:`solve`, with the same validation.

        Raises:
            InputError: the lengths differ, a reference is not a planar pose (or the array is not
                ``(N, 3)``), or a region is not a planar :class:`Polytope`.
        """
        t0 = time.perf_counter()
        refs = self._batch_references(references)
        regions = list(regions) if not isinstance(regions, Polytope) else [regions]
        if len(regions) != len(refs):
            raise InputError(f"solve_batch got {len(refs)} references but {len(regions)} regions")
        for k, region in enumerate(regions):
            if not isinstance(region, Polytope):
                raise InputError(f"regions[{k}] must be a sos_safety.Polytope, got {type(region).__name__}")
            if region.dim != self.dim:
                raise InputError(f"regions[{k}] is {region.dim}D but the robot is {self.dim}D")
        if not refs:
            return []
        if self.dim == 3 or self.method != "branch":
            return [self.solve(r, g) for r, g in zip(refs, regions, strict=True)]
        return self._solve_batch_planar(refs, regions, t0)

    def _batch_references(self, references) -> list:
        if self.dim == 3:
            return [Pose3D.coerce(r, f"references[{k}]") for k, r in enumerate(references)]
        if isinstance(references, np.ndarray):
            if references.ndim != 2 or references.shape[1] != 3:
                raise InputError(f"references must be an (N, 3) array of (x, y, yaw), got shape {references.shape}")
            return [Pose2D(*row) for row in references.tolist()]
        if isinstance(references, Pose2D):
            return [references]
        return [Pose2D.coerce(r, f"references[{k}]") for k, r in enumerate(references)]

    @staticmethod
    def _stack_regions(regions: list[Polytope]) -> tuple[np.ndarray, np.ndarray]:
        """``A (N, m, 2)`` and ``b (N, m)`` of planar regions, padded to the largest face count by
        repeating each region's last face (which changes neither the region nor any check)."""
        counts = np.array([region.n_faces for region in regions])
        m = int(counts.max())
        # one gather from the concatenated faces instead of four copies per region
        first = np.cumsum(counts) - counts
        index = first[:, None] + np.minimum(np.arange(m), counts[:, None] - 1)
        A = np.concatenate([region.A for region in regions])[index]
        b = np.concatenate([region.b for region in regions])[index]
        return A, b

    def _start_certificates(self, A: np.ndarray, b: np.ndarray) -> list[Certificate]:
        """What ``certify(robot, region)`` returns for each stacked region, computed at once by
        the same geometry (:func:`sos_safety.certify.planar_slacks` at the identity pose)."""
        N = A.shape[0]
        eye = np.broadcast_to(np.eye(2), (N, 1, 2, 2))
        slack = planar_slacks(self.robot, A, b, eye, np.zeros((N, 1, 2)))[:, 0]
        method, res = self._check_method
        return [
            Certificate(mg >= 0.0, mg, f, method, res)
            for mg, f in zip(slack.min(axis=1).tolist(), slack.argmin(axis=1).tolist(), strict=True)
        ]

    def _solve_batch_planar(self, refs: list[Pose2D], regions: list[Polytope], t0: float) -> list[Solution]:
        A, b = self._stack_regions(regions)
        if self._fast is not None:
            xyy = np.array([(r.x, r.y, r.yaw) for r in refs])
            sols = self._solve_batch_fast(xyy, A, b, None, t0)
            if sols is not None:
                return sols
        return self._solve_batch_from(refs, A, b, self._start_certificates(A, b), t0)

    def _solve_batch_fast(
        self, xyy: np.ndarray, A: np.ndarray, b: np.ndarray, start_margin: np.ndarray | None, t0: float
    ) -> list[Solution] | None:
        """The batched planar fast path: one compiled call (:func:`_solve_batch_kernel`) for the
        references ``xyy (N, 3)`` and stacked regions, then a :class:`Solution` per row;
        ``start_margin (N,)``: the start certificates' margins where the caller has them (all
        ``>= 0``). ``None`` where the kernel raised."""
        N = len(xyy)
        out = np.empty((N, _N_OUT))
        given = start_margin is not None
        sm = np.ascontiguousarray(start_margin, dtype=np.float64) if given else _NO_STARTS
        xyy = np.ascontiguousarray(xyy, dtype=np.float64)
        if not self._retry_fast(_solve_batch_kernel, A, b, xyy, given, sm, out, first=True):
            return None
        twists = list(out[:, _O_TWIST : _O_TWIST + 3].copy())
        v_hats = list(out[:, _O_V : _O_V + 2].copy())
        sols = [
            self._fast_solution(row, tw, v, None)
            for row, tw, v in zip(out.tolist(), twists, v_hats, strict=True)
        ]
        per = (time.perf_counter() - t0) / N
        for sol in sols:
            sol.__dict__["solve_time"] = per  # frozen dataclass: set once, before it is returned
        return sols

    def _solve_batch_from(
        self,
        refs: list[Pose2D],
        A: np.ndarray,
        b: np.ndarray,
        starts: list[Certificate],
        t0: float,
    ) -> list[Solution]:
        """The batched planar solve after validation, given the stacked regions and the start
        certificates (the batched safety filter has them already)."""
        N = len(refs)
        # (x, y, cos yaw, sin yaw) of every reference in one array: the numbers of
        # Pose2D.translation and .rotation (math.cos, math.sin) without two arrays per reference
        xycs = np.array([(r.x, r.y, math.cos(r.yaw), math.sin(r.yaw)) for r in refs])
        core = self._batch_core(A, b, xycs, np.array([c.margin for c in starts]))
        extras = [{} for _ in range(N)]
        cost_rows = [] if core.error else core.branch_costs.tolist()
        for k in range(N):
            if not starts[k].contained:
                extras[k] = {"start_margin": starts[k].margin}
            elif core.error:
                extras[k] = {"error": "solver raised"}
            else:
                extras[k] = {"branch_costs": dict(zip(SCREW_W_VALUES, cost_rows[k], strict=True))}
        for k in np.flatnonzero(core.rejected).tolist():
            extras[k]["rejected_margin"] = float(core.check_margin[k])
        out: list[Solution | None] = [None] * N
        idx = np.flatnonzero(core.moving)
        if len(idx):
            poses = [Pose2D(x, y, a) for (x, y), a in zip(core.P[idx].tolist(), core.yaw[idx].tolist(), strict=True)]
            costs, margins, ws = core.cost[idx].tolist(), core.check_margin[idx].tolist(), core.w[idx].tolist()
            for j, k in enumerate(idx.tolist()):
                out[k] = Solution(
                    twist=core.twist[k],
                    pose=poses[j],
                    cost=costs[j],
                    certified=True,
                    status="optimal",
                    solve_time=0.0,
                    w=ws[j],
                    v_hat=core.v_hat[k],
                    margin=margins[j],
                    method=self.method,
                    extras=extras[k],
                )
        for k in range(N):
            if out[k] is None:
                status = "unsafe_start" if not starts[k].contained else "stopped"
                out[k] = self._zero(refs[k], starts[k], status, t0, extras[k])
        per = (time.perf_counter() - t0) / N
        for sol in out:
            object.__setattr__(sol, "solve_time", per)  # frozen dataclass: set once, before it is returned
        return out

    def _batch_core(
        self, A: np.ndarray, b: np.ndarray, xycs: np.ndarray, start_margin: np.ndarray, backend: str = "numba"
    ) -> _BatchCore:
        """The vectorized planar solve of ``N`` stacked scenarios: the branch programs, the best
        branch per scenario (the first minimum: the tie-breaking of ``min()`` in
        :meth:`_solve_branch`), the independent check of every command, and the reached poses,
        twists and costs of those that pass. ``xycs (N, 4)``: ``(x, y, cos yaw, sin yaw)`` of
        the references; ``start_margin (N,)``: the start certificates' margins. The numpy path
        of the batched solves (robots without an exact support table, and the reference of the
        compiled path with ``backend="numpy"``: the branch programs and the check in numpy)."""
        N = len(xycs)
        p_r = xycs[:, :2]
        vec_R_r = xycs[:, [2, 3, 3, 2]] * np.array([1.0, 1.0, -1.0, 1.0])  # column-major vec R
        core = _BatchCore(N)
        try:
            v, costs = self.branches.solve_arrays(A, b, p_r, vec_R_r, backend)
        except Exception:  # never let a solver failure escape into the control loop
            logger.exception("batched solver raised; stopping")
            core.error = True
            return core
        rows = np.arange(N)
        best = costs.argmin(axis=1)
        core.branch_costs = costs
        found = np.flatnonzero(np.isfinite(costs[rows, best]) & (start_margin >= 0.0))
        if not len(found):
            return core
        w_f, v_f = self.branches._w[best[found]], v[found, best[found]]
        margins, _ = certify_screw_motions(
            self.robot, A[found], b[found], w_f, v_f, self.config.theta, self._substeps, backend
        )
        core.check_margin[found] = margins
        passed = margins >= 0.0
        for m in margins[~passed].tolist():
            logger.warning("command failed the independent check (margin %.3g m); stopping", m)
        core.rejected[found[~passed]] = True
        idx = found[passed]
        if not len(idx):
            return core
        w_m, v_m = w_f[passed], v_f[passed]
        cfg = self.config
        core.moving[idx] = True
        core.w[idx] = w_m
        core.v_hat[idx] = v_m
        core.twist[idx] = cfg.omega_max * np.concatenate([v_m, w_m[:, None]], axis=1)
        core.P[idx] = (self.branches._M_end_stack[best[idx]] @ v_m[:, :, None])[:, :, 0]
        core.yaw[idx] = w_m * cfg.theta
        core.cost[idx] = self._pose_costs(core.P[idx], core.yaw[idx], p_r[idx], vec_R_r[idx])
        return core

    def solve_batch_arrays(
        self, references: np.ndarray, A: np.ndarray, b: np.ndarray, backend: str = "numba"
    ) -> BatchSolution:
        """:meth:`solve_batch` on arrays, with the results as arrays: no object per scenario.

        For sweeps and vectorized training where the regions are arrays already. ``references``
        ``(N, 3)`` rows ``(x, y, yaw)``; ``A (N, m, 2)`` and ``b (N, m)`` the regions (a region
        with fewer faces repeats one of its rows; :meth:`stack_regions` builds them from
        :class:`Polytope` objects). Rows are normalized as :class:`Polytope` does. Each entry of
        the returned :class:`BatchSolution` equals the field of :meth:`solve` on the same
        scenario (twist, ``w``, ``v_hat``, cost, status, certified, margin; tested to 1e-9);
        planar robots with the ``"branch"`` method only.

        ``backend="numba"`` (default): one compiled call (:func:`_solve_batch_kernel`: start
        certificates, branch programs, best branch, independent check, poses, twists and costs)
        for robots with an exact support table (polygons, ellipse), else the numpy path;
        ``"numpy"``: the numpy path (:meth:`_batch_core` with the numpy branch programs and
        check), the reference the compiled one is tested against.

        Raises:
            InputError: shapes that do not match, NaN or inf, a zero row of ``A``.
            ConfigError: a 3D robot or the ``"moment"`` method.
        """
        t0 = time.perf_counter()
        if self.dim != 2 or self.method != "branch":
            raise ConfigError('solve_batch_arrays is for planar robots with method "branch" (or "auto")')
        if backend not in ("numba", "numpy"):
            raise ValueError(f'backend must be "numba" or "numpy", got {backend!r}')
        try:
            refs = np.asarray(references, dtype=float)
            A = np.asarray(A, dtype=float)
            b = np.asarray(b, dtype=float)
        except (TypeError, ValueError) as exc:
            raise InputError("references, A and b must be numeric arrays") from exc
        if refs.ndim != 2 or refs.shape[1] != 3:
            raise InputError(f"references must have shape (N, 3), rows (x, y, yaw), got {refs.shape}")
        N = len(refs)
        if A.ndim != 3 or A.shape[0] != N or A.shape[2] != 2 or b.shape != A.shape[:2] or A.shape[1] == 0:
            raise InputError(f"A must have shape (N, m, 2) and b (N, m) with N = {N}, got {A.shape} and {b.shape}")
        if not (np.all(np.isfinite(refs)) and np.all(np.isfinite(A)) and np.all(np.isfinite(b))):
            raise InputError("references, A and b must be finite (no NaN or inf)")
        norms = np.hypot(A[..., 0], A[..., 1])
        if np.any(norms == 0.0):
            raise InputError("A has a zero row: every face needs a normal")
        A, b = A / norms[..., None], b / norms
        if backend == "numba" and self._fast is not None:
            out = np.empty((N, _N_OUT))
            refs = np.ascontiguousarray(refs)
            if self._retry_fast(_solve_batch_kernel, A, b, refs, False, _NO_STARTS, out, first=True):
                code = out[:, _O_STATUS].astype(np.int64)
                return BatchSolution(
                    twist=out[:, _O_TWIST : _O_TWIST + 3].copy(),
                    w=out[:, _O_W].astype(np.int64),
                    v_hat=out[:, _O_V : _O_V + 2].copy(),
                    cost=out[:, _O_COST].copy(),
                    certified=code != 2,
                    status=_FAST_STATUS_ARRAY[code],
                    margin=out[:, _O_MARGIN].copy(),
                    solve_time=(time.perf_counter() - t0) / max(N, 1),
                )
        eye = np.broadcast_to(np.eye(2), (N, 1, 2, 2))
        start_margin = planar_slacks(self.robot, A, b, eye, np.zeros((N, 1, 2)))[:, 0].min(axis=1)
        xycs = np.column_stack([refs[:, :2], np.cos(refs[:, 2]), np.sin(refs[:, 2])])
        core = self._batch_core(A, b, xycs, start_margin, backend)
        started = start_margin >= 0.0
        moving = core.moving
        # The zero twist where nothing moves: the reached pose is the start (cost to the reference).
        p_r = xycs[:, :2]
        vec_R_r = xycs[:, [2, 3, 3, 2]] * np.array([1.0, 1.0, -1.0, 1.0])
        cost = np.where(moving, core.cost, self._pose_costs(np.zeros((N, 2)), np.zeros(N), p_r, vec_R_r))
        status = np.where(moving, "optimal", np.where(started, "stopped", "unsafe_start"))
        return BatchSolution(
            twist=core.twist,
            w=core.w,
            v_hat=core.v_hat,
            cost=cost,
            certified=moving | started,
            status=status,
            margin=np.where(moving, core.check_margin, start_margin),
            solve_time=(time.perf_counter() - t0) / max(N, 1),
        )

    @staticmethod
    def stack_regions(regions) -> tuple[np.ndarray, np.ndarray]:
        """``A (N, m, 2)`` and ``b (N, m)`` of planar regions for :meth:`solve_batch_arrays`,
        padded to the largest face count by repeating each region's last face (which changes
        neither the region nor any check)."""
        regions = list(regions)
        for k, region in enumerate(regions):
            if not isinstance(region, Polytope) or region.dim != 2:
                raise InputError(f"regions[{k}] must be a planar sos_safety.Polytope, got {region!r}")
        if not regions:
            raise InputError("stack_regions needs at least one region")
        return SafeTwistController._stack_regions(regions)

    def _pose_costs(self, P: np.ndarray, yaw: np.ndarray, p_r: np.ndarray, vec_R_r: np.ndarray) -> np.ndarray:
        """``J`` of reached planar poses ``(P, yaw)`` against references, as :meth:`_pose_cost`."""
        c, s = np.cos(yaw), np.sin(yaw)
        e_p = P - p_r
        e_R = np.stack([c, s, -s, c], axis=1) - vec_R_r  # column-major vec R
        cfg = self.config
        return ((e_p @ cfg.Q_p) * e_p).sum(axis=1) + ((e_R @ cfg.Q_R) * e_R).sum(axis=1)

    # ------------------------------------------------------------------------------------------
    def _solve_branch(self, reference, region):
        results = self.branches.solve(reference, region)
        best = min(results, key=lambda r: r.cost)
        extras = {"branch_costs": {r.w: r.cost for r in results}}
        if best.v_hat is None:
            return 0, np.zeros(2), "stopped", extras
        return best.w, best.v_hat, "optimal", extras

    def _moment_program(self, n_faces: int) -> MomentProgram:
        prog = self._moment_programs.get(n_faces)
        if prog is None:
            prog = self._moment_programs[n_faces] = MomentProgram(
                self.robot, self.config, n_faces, self.config.moment_order
            )
        return prog

    def _solve_moment(self, reference, region):
        """The command from the relaxation's moments (see the module docstring)."""
        prog = self._moment_program(region.n_faces)
        sol = prog.solve(reference, region)
        extras = {
            "relaxation_bound": sol.bound,
            "rank": sol.rank,
            "rank_lower": sol.rank_lower,
            "flat_global": sol.flat,
            "solver_status": sol.status,
            "solver_time": sol.solver_time,
            "iterations": sol.iterations,
            "extraction": "none",
        }
        if sol.status not in ACCEPTED_STATUSES or not math.isfinite(sol.bound):
            return 0, np.zeros(2), "stopped", extras  # no moments to read: an internal solver failure
        cons = prog.point_constraints(region)
        if prog.localized:
            found = self._extract_localized(sol, cons, reference, extras)
        else:
            extras["flat"] = sol.flat
            found = self._extract_global(sol, cons, extras)
        if found is None:
            return 0, np.zeros(2), "stopped", extras
        w, v, extras["extraction"] = found
        cost = self.cost(w, v, reference)
        tol = optimality_tolerance(sol.bound)
        extras["optimality_gap"] = cost - sol.bound
        extras["optimality_tol"] = tol
        # The command is feasible for the certified problem and J_{k,l} <= J_k, so meeting the
        # bound certifies global optimality; nothing else does.
        return w, v, "optimal" if cost - sol.bound <= tol else "fallback", extras

    def _extract_localized(self, sol: MomentSolution, cons, reference, extras: dict):
        """Per branch: the atom of the localized moment matrix (its conditional mean; the point
        mass itself when the matrix is flat of rank one), projected into the relaxation's
        certificates for that ``w``. The cheapest candidate wins."""
        extras["flat"] = {b.w: b.flat for b in sol.branches}
        extras["branches"] = info = {}
        best = None
        for b in sol.branches:
            v, moved = self._project(cons[b.w], b.v_hat)
            info[b.w] = {
                "mass": b.mass,
                "rank": b.rank,
                "rank_lower": b.rank_lower,
                "flat": b.flat,
                "w_read": b.w_read,
                "polish_distance": moved,
            }
            if v is None:
                continue
            info[b.w]["cost"] = cost = self.cost(b.w, v, reference)
            if best is None or cost < best[0]:
                best = (cost, b, v, moved)
        if best is None:
            return None
        _, b, v, extras["polish_distance"] = best
        return b.w, v, "localized_atom" if b.flat_rank_one else "localized_mean"

    def _extract_global(self, sol: MomentSolution, cons, extras: dict):
        """Paper Theorem 1 and its fallback on the global moment matrix.

        Flat of rank one: ``u* = L_y(u)`` is the minimizer; it is rounded onto ``G`` (a no-op
        up to solver accuracy) and projected into the relaxation's certificates. Otherwise the
        paper's fallback: normalize ``u*`` into ``G`` and scale ``v_hat`` to the largest
        fraction the certificates allow (linear in the scale for fixed ``w``); if even that fails
        with the rounded ``w``, try ``w = 0``.
        """
        u = np.where(np.isfinite(sol.u), sol.u, 0.0)
        w = int(SCREW_W_VALUES[int(np.argmin([abs(u[0] - c) for c in SCREW_W_VALUES]))])
        v = self._into_disk(u[1:])
        if sol.flat_rank_one:
            v_fixed, _ = self._project(cons[w], v)
            if v_fixed is not None:
                extras["polish_distance"] = float(np.hypot(*(v_fixed - u[1:])))
                return w, v_fixed, "global_atom"
        for w_try in (w, 0) if w != 0 else (0,):
            G, h = cons[w_try]
            s = ScrewBranches.max_scale(G, h - FEASIBILITY_SHRINK, v)
            if s is None:
                continue
            extras["fallback_scale"] = s
            extras["polish_distance"] = float(np.hypot(*(s * v - u[1:])))
            return w_try, s * v, "paper_fallback"
        return None

    def _project(self, constraints, v):
        """Euclidean projection of ``v`` onto ``{G v <= h, |v| <= v_limit}`` (the relaxation's
        certificates for one ``w``, :meth:`MomentProgram.point_constraints`), by the exact 2-D QP.
        Interior-point iterates sit ~1e-8 off their active faces; the faces are tightened by
        ``FEASIBILITY_SHRINK`` so that a projected command is strictly inside."""
        G, h = constraints
        v = np.where(np.isfinite(v), v, 0.0).astype(float)
        p, _ = solve_qp2(np.eye(2), -v, G, h - FEASIBILITY_SHRINK, self.config.v_limit, 0.4 * FEASIBILITY_SHRINK)
        if p is None:
            return None, np.inf
        return p, float(np.hypot(*(p - v)))

    def _into_disk(self, v: np.ndarray) -> np.ndarray:
        v = np.where(np.isfinite(v), v, 0.0).astype(float)
        n = float(np.hypot(*v))
        return v * (self.config.v_limit / n) if n > self.config.v_limit else v

    def _make(self, w, v, reference, cert: Certificate, status, t0, extras) -> Solution:
        v = np.asarray(v, dtype=float)
        if self.dim == 3:
            w = np.asarray(w, dtype=float)
            twist = screw_to_twist3(w, v, self.config.omega_max)
            pose = screw_pose3(w, v, self.config.theta)
        else:
            w = int(w)
            twist = screw_to_twist(w, v, self.config.omega_max)
            pose = screw_pose(w, v, self.config.theta)
        return Solution(
            twist=twist,
            pose=pose,
            cost=self._pose_cost(pose, reference),
            certified=bool(cert.contained),
            status=status,
            solve_time=time.perf_counter() - t0,
            w=w,
            v_hat=v,
            margin=cert.margin,
            method=self.method,
            extras=extras,
        )

    def _zero(self, reference, start: Certificate, status, t0, extras) -> Solution:
        if self.dim == 3:
            return self._make(np.zeros(3), np.zeros(3), reference, start, status, t0, extras)
        return self._make(0, np.zeros(2), reference, start, status, t0, extras)


# ----------------------------------------------------------------------------------------------
# The compiled planar fast path: one call per solve (or per batch) after validation.
#
# Per scenario, in the order of SafeTwistController._solve_from: the start certificate (the
# independent check's code, sos_safety.certify._face_slacks_min), the three branch programs (the
# solver's code, sos_safety.branches._branches_one), the best branch (the first minimum), the
# independent check of its command (sos_safety.certify._twist_margin: the SE(2) exponential and
# the robot's own geometry, nothing of the solver's tables), then the reached pose, the twist
# and the cost. The numpy path above (_solve_from with fast=False, _batch_core) computes the same
# formulas; the tests hold the two together to rounding.
#
# numba's on-disk cache of these kernels is keyed on this file only: the cache files older than
# the kernels they call in branches.py, certify.py and qp2d.py are dropped before compiling.
# ----------------------------------------------------------------------------------------------
drop_stale_caches(__file__, "branches.py", "certify.py", "qp2d.py")
#: Slots of one scenario's output row (_fast_scenario).
_O_TWIST, _O_W, _O_V, _O_COST, _O_MARGIN, _O_STATUS = 0, 3, 4, 6, 7, 8
_O_POSE, _O_BRANCH, _O_START, _O_CHECK, _O_REJECTED = 9, 12, 15, 16, 17
_N_OUT = 18
#: _O_STATUS codes, indices into _FAST_STATUSES
_FAST_STATUSES = ("optimal", "stopped", "unsafe_start")
_FAST_STATUS_ARRAY = np.array(_FAST_STATUSES)
_NO_STARTS = np.zeros(0)
_NO_STARTS.setflags(write=False)


@_njit()
def _pose_cost_at(
    T: np.ndarray, px: float, py: float, yaw: float, x: float, y: float, c_r: float, s_r: float
) -> float:
    """``J`` of the reached pose ``(px, py, yaw)`` against the reference ``(x, y)``, rotation
    ``[[c_r, -s_r], [s_r, c_r]]``: :meth:`SafeTwistController._pose_cost` (``Q_p``, ``Q_R`` from
    the solver's packed tables)."""
    o_Qp, o_QR = int(T[_T_QP]), int(T[_T_QR])
    c, s = np.cos(yaw), np.sin(yaw)
    e0, e1 = px - x, py - y
    r0, r1, r2, r3 = c - c_r, s - s_r, -s - -s_r, c - c_r  # column-major vec R - vec R_r
    J = (e0 * T[o_Qp] + e1 * T[o_Qp + 2]) * e0 + (e0 * T[o_Qp + 1] + e1 * T[o_Qp + 3]) * e1
    JR = 0.0
    for j in range(4):
        t = r0 * T[o_QR + j] + r1 * T[o_QR + 4 + j] + r2 * T[o_QR + 8 + j] + r3 * T[o_QR + 12 + j]
        JR += t * (r0 if j == 0 else r1 if j == 1 else r2 if j == 2 else r3)
    return J + JR


@_njit()
def _fast_scratch(rows: int) -> tuple:
    """Work space of _fast_scenario for regions of up to ``rows`` branch rows."""
    qp = (
        np.empty(rows),
        np.empty(rows),
        np.empty(rows),
        np.empty(rows),
        np.empty(4, dtype=np.complex128),
        np.empty(5, dtype=np.complex128),
        np.empty(4, dtype=np.complex128),
        np.empty(4),
    )
    return np.empty((rows, 2)), np.empty(rows), np.empty(4), np.empty((3, 2)), np.empty(3), qp


@_njit()
def _fast_scenario(
    T: np.ndarray,
    C: np.ndarray,
    F: np.ndarray,
    A: np.ndarray,
    b: np.ndarray,
    x: float,
    y: float,
    yaw: float,
    given: bool,
    start_margin: float,
    out: np.ndarray,
    work: tuple,
) -> None:
    """One planar scenario of the fast path into ``out (_N_OUT,)``. ``T``: the solver's tables
    (:attr:`ScrewBranches.tables`); ``C``: the robot's check table
    (:func:`sos_safety.certify.check_table`); ``F = (theta, omega_max, substeps or 0)``;
    ``given``: ``start_margin`` is the start certificate's margin (else it is computed)."""
    G, h, vR, v, J, qp = work
    theta, omega_max, substeps = F[0], F[1], int(F[2])
    nf = _n_faces(A, b)
    c_r, s_r = np.cos(yaw), np.sin(yaw)
    sm = start_margin if given else _face_slacks_min(C, A, b, nf, 1.0, 0.0, 0.0, 0.0)[0]
    # the zero twist (the stop, whose cost is that of the start pose), replaced below by a
    # certified moving command
    for i in range(_N_OUT):
        out[i] = 0.0
    out[_O_MARGIN] = sm
    out[_O_START] = sm
    out[_O_CHECK] = np.nan
    for k in range(3):
        out[_O_BRANCH + k] = np.nan
    if not (sm >= 0.0):  # the robot is not inside now
        out[_O_COST] = _pose_cost_at(T, 0.0, 0.0, 0.0, x, y, c_r, s_r)
        out[_O_STATUS] = 2
        return
    out[_O_STATUS] = 1
    vR[0], vR[1], vR[2], vR[3] = c_r, s_r, -s_r, c_r
    _branches_one(T, A, b, nf, x, y, vR, v, J, G, h, qp)
    best = 0
    for k in range(3):
        out[_O_BRANCH + k] = J[k]
        if J[k] < J[best]:
            best = k
    if not np.isfinite(J[best]):  # no branch is feasible: stop
        out[_O_COST] = _pose_cost_at(T, 0.0, 0.0, 0.0, x, y, c_r, s_r)
        return
    w = 0.0 if best == 0 else (1.0 if best == 1 else -1.0)  # SCREW_W_VALUES
    v0, v1 = v[best, 0], v[best, 1]
    cm = _twist_margin(C, A, b, nf, v0, v1, w, theta, substeps)[0]
    out[_O_CHECK] = cm
    if not (cm >= 0.0):  # the command failed the independent check: stop
        out[_O_COST] = _pose_cost_at(T, 0.0, 0.0, 0.0, x, y, c_r, s_r)
        out[_O_REJECTED] = 1.0
        return
    o = int(T[_T_MEND]) + 4 * best
    px = T[o] * v0 + T[o + 1] * v1
    py = T[o + 2] * v0 + T[o + 3] * v1
    out[_O_TWIST] = omega_max * v0
    out[_O_TWIST + 1] = omega_max * v1
    out[_O_TWIST + 2] = omega_max * w
    out[_O_W] = w
    out[_O_V] = v0
    out[_O_V + 1] = v1
    out[_O_POSE] = px
    out[_O_POSE + 1] = py
    out[_O_POSE + 2] = w * theta
    out[_O_COST] = _pose_cost_at(T, px, py, w * theta, x, y, c_r, s_r)
    out[_O_MARGIN] = cm
    out[_O_STATUS] = 0


@_njit(
    numba.void(
        RO1, RO1, RO1, RO2, RO1, numba.float64, numba.float64, numba.float64, numba.boolean, numba.float64, W1
    )
)
def _solve_one_kernel(
    T: np.ndarray,
    C: np.ndarray,
    F: np.ndarray,
    A: np.ndarray,
    b: np.ndarray,
    x: float,
    y: float,
    yaw: float,
    given: bool,
    start_margin: float,
    out: np.ndarray,
) -> None:
    """:meth:`SafeTwistController.solve` of one planar scenario, region ``A (m, 2)``, ``b (m,)``,
    reference ``(x, y, yaw)``, into ``out (_N_OUT,)`` (see _fast_scenario)."""
    work = _fast_scratch(int(T[2]) * b.shape[0])
    _fast_scenario(T, C, F, A, b, x, y, yaw, given, start_margin, out, work)


@_njit(numba.void(RO1, RO1, RO1, RO3, RO2, RO2, numba.boolean, RO1, W2))
def _solve_batch_kernel(
    T: np.ndarray,
    C: np.ndarray,
    F: np.ndarray,
    A: np.ndarray,
    b: np.ndarray,
    refs: np.ndarray,
    given: bool,
    start_margins: np.ndarray,
    out: np.ndarray,
) -> None:
    """:func:`_solve_one_kernel` for ``N`` stacked regions ``A (N, m, 2)``, ``b (N, m)`` (padded by
    repeating a row: the repeats are skipped, see sos_safety.certify._n_faces) and references
    ``refs (N, 3)``, into ``out (N, _N_OUT)``; ``start_margins (N,)`` where ``given``."""
    work = _fast_scratch(int(T[2]) * b.shape[1])
    for n in range(b.shape[0]):
        sm = start_margins[n] if given else 0.0
        _fast_scenario(T, C, F, A[n], b[n], refs[n, 0], refs[n, 1], refs[n, 2], given, sm, out[n], work)
