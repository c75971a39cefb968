"""The 3D controller: the certified tracking problem over ``u = (omega_hat, v_hat) in R^6``.

With ``omega_hat`` fixed the problem is convex in ``v_hat`` (``R`` is constant, ``p = M v_hat``
linear, each face certificate the linear inequality ``a_i^T M v <= b_i - h(R^T a_i)`` with ``h``
the quadratic-module support bound, and the ball ``|v| <= v_limit``), so everything reduces to
choosing ``omega_hat`` on the screw variety ``{0} u S^2``:

* planar motion (``ControllerConfig.motion = "planar"``): the variety is ``{0, +e_z, -e_z}``,
  finite, and the three convex programs (exact 2-D QPs) give the global optimum, as in the
  planar controller;
* spatial motion: the moment relaxation (:mod:`sos_safety.spatial_relaxation`) gives a lower
  bound and candidate axes (its first moment and the leading eigenvectors of
  ``L(omega omega^T)``); each candidate, the reference's own rotation axis, the coordinate axes
  and ``omega_hat = 0`` are evaluated exactly, the best sphere candidates are polished by SLSQP
  on ``(omega_hat, v_hat)`` (analytic gradients, :meth:`SpatialSolver.polish_problem`), and the
  polished axis gets its exact convex program. The result is
  ``"optimal"`` when its cost meets the relaxation bound (a certificate of global optimality),
  ``"fallback"`` otherwise (certified safe, optimality not certified). If the relaxation fails,
  the candidates still give a certified command (the paper's fallback in spirit).

Speed (``scripts/bench_solver_3d.py``): the relaxation is solved in stages (``staged``): first
with the face certificates imposed alone (small), and only when no candidate meets that bound
with them localized by ``z = (1, omega_hat)`` (tight); the bound used is the larger of the two.
Faces and (polyhedra) vertex certificates that are implied on the whole variety are dropped
first (``screen_faces``, ``screen_vertices``). The bound is
:meth:`SpatialMomentProgram.dual_bound`, valid for whatever dual vector the solver returns, so
the solver may run with iterative refinement off (``RELAXATION_SETTINGS``).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, replace

import clarabel
import numpy as np
import scipy.sparse as sp
from scipy.optimize import minimize

from .branches import FEASIBILITY_SHRINK
from .certificates import SupportEvaluator
from .certify import sampling_resolution, sweep_margin
from .geometry import Polytope, Shape
from .geometry3d import Ellipsoid, Polyhedron, Pose3D
from .kinematics3d import hat, screw_rotation3, screw_translation_matrix3
from .qp2d import solve_qp2
from .spatial_relaxation import SpatialMomentProgram

logger = logging.getLogger(__name__)

#: Face bounds are tightened by this much in the convex programs so that interior-point
#: solutions stay strictly inside (the planar controller's FEASIBILITY_SHRINK, scaled up to
#: interior-point accuracy).
QP_SHRINK = 1e-8
#: Clearance (m) the SLSQP polish keeps from every face (see SpatialSolver._polish).
POLISH_BACKOFF = 1e-6
#: The command is "optimal" when its cost is within this of the relaxation bound.
GAP_ABS, GAP_REL = 1e-6, 1e-5


def _kkt_settings() -> dict:
    """Clarabel's supernodal ``faer`` factorization, 3-4x faster than QDLDL on the dense blocks
    of these PSD cones (one thread: the second core is worth less than its overhead here);
    QDLDL where the build lacks faer."""
    st = clarabel.DefaultSettings()
    st.verbose = False
    st.direct_solve_method = "faer"
    try:
        clarabel.DefaultSolver(
            sp.csc_matrix((1, 1)),
            np.zeros(1),
            sp.csc_matrix(np.ones((1, 1))),
            np.ones(1),
            [clarabel.NonnegativeConeT(1)],
            st,
        )
    except BaseException:  # noqa: BLE001 - the Rust side raises a PanicException for unknown methods
        logger.info("clarabel has no faer backend here; using qdldl")
        return {}
    return {"direct_solve_method": "faer", "max_threads": 1}


KKT_SETTINGS = _kkt_settings()
#: The relaxation's Clarabel settings. Iterative refinement of the KKT solves is off: it took
#: about a third of the solve time, the iteration counts and bounds stay the same (bounds within
#: 1e-7 on the benchmark scenarios) and the bound no longer relies on the solver's accuracy
#: (SpatialMomentProgram.dual_bound).
RELAXATION_SETTINGS = {**KKT_SETTINGS, "iterative_refinement_enable": False}


@dataclass
class AxisResult:
    omega: np.ndarray
    v_hat: np.ndarray | None
    cost: float


class SpatialSolver:
    """Solves the 3D problem for one robot and configuration (built by SafeTwistController)."""

    def __init__(self, robot: Shape, config, support: SupportEvaluator):
        self.robot, self.config, self.support = robot, config, support
        self.planar = config.motion == "planar"
        self.margin = config.margin + sampling_resolution(robot)
        if config.certify_sweep:  # the end pose's margin carries the whole helix (certify_twist)
            self.margin += sweep_margin(robot, config.v_limit, config.theta, 1)
        self._programs: dict[tuple, SpatialMomentProgram] = {}
        #: Drop faces no command can reach from the relaxation (exact; see screen_faces).
        self.screen = True
        #: Polyhedra: drop vertex certificates implied on G (exact; see screen_vertices).
        self.screen_vertex_certificates = True
        #: Run the unlocalized relaxation first and the localized one only when no candidate
        #: meets the first bound (see solve); ``False``: the configured relaxation alone.
        self.staged = True
        #: SLSQP polish with analytic gradients and per-vertex face constraints (polyhedra,
        #: ellipsoids); ``False``: differenced gradients of the max over vertices, as before.
        self.analytic_polish = True
        #: Clarabel settings of the relaxations compiled from now on.
        self.relaxation_settings = dict(RELAXATION_SETTINGS)
        if isinstance(robot, Polyhedron):
            self._polish_points = robot.vertices
        elif isinstance(robot, Ellipsoid):
            self._polish_points = None
        else:  # polishing only proposes an axis; the exact program then uses the SOS bound
            self._polish_points = robot.boundary(512)

    # ------------------------------------------------------------------------------------------
    def program(
        self, n_faces: int, localized: bool | None = None, n_vertices: int | None = None
    ) -> SpatialMomentProgram:
        """The compiled relaxation for ``n_faces`` faces, with the face certificates localized by
        ``z = (1, omega_hat)`` or not (``None``: as ``config.localize_branches`` says), and for
        polyhedra ``n_vertices`` vertex certificates per face (``None``: every vertex)."""
        localized = self.config.localize_branches if localized is None else localized
        key = (n_faces, localized, n_vertices)
        prog = self._programs.get(key)
        if prog is None:
            cfg = (
                self.config
                if localized == self.config.localize_branches
                else replace(self.config, localize_branches=localized)
            )
            prog = self._programs[key] = SpatialMomentProgram(
                self.robot, cfg, n_faces, self.margin, self.planar, n_vertices
            )
            prog.program.settings_overrides = self.relaxation_settings
        return prog

    def solve(self, reference: Pose3D, region: Polytope, use_relaxation: bool):
        """``(omega_hat, v_hat, status, extras)``; ``status`` ``"stopped"`` when nothing moving
        is certified.

        With ``staged`` (and localized certificates configured) the unlocalized relaxation runs
        first; only when no candidate meets its bound does the localized one run, and the larger
        of the two bounds is used (each is a valid lower bound, so their maximum is one)."""
        extras: dict = {}
        bound = math.nan
        results: list[AxisResult] = []
        if use_relaxation:
            near, vertices, stages = self.relaxation_inputs(region)
            extras.update(relaxation_faces=near.n_faces, relaxation_time=0.0, solver_time=0.0, iterations=0)
            if vertices is not None:
                extras["relaxation_vertices"] = vertices.shape[1]
        else:
            near, vertices, stages = region, None, (None,)
        n_vertices = None if vertices is None else vertices.shape[1]
        for localized in stages:
            sol = None
            if localized is not None:
                t0 = time.perf_counter()
                sol = self.program(near.n_faces, localized, n_vertices).solve(reference, near, vertices)
                if math.isfinite(sol.bound):  # valid whatever the solver's status (see dual_bound)
                    bound = sol.bound if math.isnan(bound) else max(bound, sol.bound)
                extras["relaxation_time"] += time.perf_counter() - t0
                extras["solver_time"] += sol.solver_time
                extras["iterations"] += sol.iterations
                extras.update(
                    rank=sol.rank,
                    solver_status=sol.status,
                    relaxation_stages=1 + (localized is True and len(stages) == 2),
                )
            if self._search(reference, region, sol, bound, results):
                break
        if use_relaxation:
            extras["relaxation_bound"] = bound
        feasible = [r for r in results if r.v_hat is not None]
        extras["candidates"] = len(results)
        if not feasible:
            return np.zeros(3), np.zeros(3), "stopped", extras
        best = min(feasible, key=lambda r: r.cost)
        if self.planar:
            status = "optimal"  # the whole (finite) variety is enumerated
        else:
            extras["gap"] = best.cost - bound
            status = "optimal" if _meets(best, bound) else "fallback"
        return best.omega, best.v_hat, status, extras

    def relaxation_inputs(self, region: Polytope) -> tuple[Polytope, np.ndarray | None, tuple]:
        """``(faces, vertices, stages)`` the relaxation runs on: the screened faces, the vertex
        certificates kept (polyhedra) and the ``localized`` flag of each stage."""
        near, vertices = self.screen_faces(region), None
        if isinstance(self.robot, Polyhedron) and self.screen and self.screen_vertex_certificates:
            near, vertices = self.screen_vertices(near)
        if self.staged and self.config.localize_branches and not self.planar:
            stages: tuple = (False, True)
        else:
            stages = (self.config.localize_branches,)
        return near, vertices, stages

    def prepare(self, region: Polytope) -> None:
        """Compile now the relaxations a solve in ``region`` would use (a first solve for a new
        number of faces or kept vertices compiles its program, 20-150 ms)."""
        near, vertices, stages = self.relaxation_inputs(region)
        for localized in stages:
            self.program(near.n_faces, localized, None if vertices is None else vertices.shape[1])

    def _search(self, reference: Pose3D, region: Polytope, sol, bound: float, results: list[AxisResult]) -> bool:
        """Append the candidates from ``sol`` to ``results`` until one meets ``bound`` (then
        ``True``: a certified global optimum, nothing else can do better) or they run out."""
        if any(_meets(r, bound) for r in results):
            return True
        start = len(results)
        for r in self._attempts(reference, region, sol, results, start):
            results.append(r)
            if _meets(r, bound):
                return True
        return False

    def _attempts(self, reference: Pose3D, region: Polytope, sol, done: list[AxisResult], start: int = 0):
        """Candidate commands, most promising first: the relaxation's point as it is and polished
        (its axis may sit a hair outside the certified set when faces are tight, so its own
        program can be infeasible), then every candidate axis, then polish from the two best
        feasible ones. ``done[start:]`` holds what has been yielded so far; axes already in
        ``done`` are skipped."""
        if self.planar:
            for w in self.candidates(reference, sol):
                yield self.solve_axis(w, reference, region)
            return
        atom = self._relaxation_point(sol)
        if atom is not None:
            yield self.solve_axis(atom.omega, reference, region)
            polished = self._polish(atom, reference, region)
            if polished is not None:
                yield polished
        for w in self.candidates(reference, sol):
            if not any(np.array_equal(w, r.omega) for r in done):
                yield self.solve_axis(w, reference, region)
        sphere = sorted((r for r in done[start:] if r.v_hat is not None and r.omega.any()), key=lambda r: r.cost)
        for r in sphere[:2]:
            polished = self._polish(r, reference, region)
            if polished is not None:
                yield polished

    def candidates(self, reference: Pose3D, sol) -> list[np.ndarray]:
        if self.planar:
            return [np.zeros(3), np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -1.0])]
        out = [np.zeros(3)]
        if sol is not None and np.all(np.isfinite(sol.omega)):
            # A first moment of norm >= 0.5 is the relaxation's point, already tried by _attempts.
            if 1e-6 < np.linalg.norm(sol.omega) < 0.5:
                out.append(sol.omega)
            evals, evecs = np.linalg.eigh(0.5 * (sol.second + sol.second.T))
            for k in (2, 1):
                if evals[k] > 1e-6:
                    out += [evecs[:, k], -evecs[:, k]]
        axis = rotation_axis(reference.rotation)
        if axis is not None:
            out.append(axis)
        out += list(np.eye(3)) + list(-np.eye(3))
        unique: list[np.ndarray] = []
        for w in out:
            n = np.linalg.norm(w)
            w = w / n if n > 0 else w
            if not any(np.allclose(w, u, atol=1e-9) for u in unique):
                unique.append(w)
        return unique

    def screen_faces(self, region: Polytope) -> Polytope:
        """The faces that some command in ``G`` could reach; the others hold for every ``u``.

        During the step a robot point ``x`` moves to ``R x + p`` with ``|p| = |M v_hat| <=
        theta v_limit`` and ``|(R - I) x| <= 2 sin(theta / 2) radius``, so a face whose clearance
        ``b_i - margin - h(a_i)`` exceeds that reach is satisfied on all of ``G``: dropping it
        from the relaxation changes nothing (the exact programs per axis keep every face)."""
        if not self.screen:
            return region
        theta = self.config.theta
        reach = theta * self.config.v_limit + 2.0 * math.sin(theta / 2.0) * self.robot.radius
        clearance = region.b - self.margin - self.support(region.A)
        keep = clearance <= reach + 1e-9
        if keep.all():
            return region
        return Polytope._trusted(np.ascontiguousarray(region.A[keep]), np.ascontiguousarray(region.b[keep]))

    def screen_vertices(self, region: Polytope) -> tuple[Polytope, np.ndarray | None]:
        """``(faces, vertices)``: for each face the polyhedron's vertices whose certificate is not
        implied on ``G`` by another's (``vertices`` ``(n_faces, K)``, rows with fewer padded with
        dropped vertices), and only the faces that keep one.

        On the variety ``|R - I| <= 2 sin(theta / 2) = rho`` and ``|p| <= theta v_limit``, so
        ``a^T R (s_j - s_k) >= a^T (s_j - s_k) - rho |a| |s_j - s_k|``: when that is positive,
        vertex ``s_j`` is always further along ``a`` than ``s_k`` and ``s_k``'s certificate
        follows from ``s_j``'s (strict, hence acyclic: every dropped vertex has an undominated
        dominator). A vertex with ``b - margin - a^T s_k > |a| (theta v_limit + rho |s_k|)``
        holds for every command. Dropping either kind leaves the certified set, hence the
        relaxation's validity, unchanged; ``rho`` is ``0`` for ``omega_hat = 0``, so it covers
        both parts of the variety."""
        S = self.robot.vertices
        theta = self.config.theta
        rho = 2.0 * math.sin(theta / 2.0)
        norms = np.linalg.norm(region.A, axis=1)
        h = region.A @ S.T  # (faces, vertices): a_i^T s_k
        dist = np.linalg.norm(S[:, None, :] - S[None, :, :], axis=2)  # |s_j - s_k|
        # dominated[i, k]: some j with a_i^T (s_j - s_k) > rho |a_i| |s_j - s_k|
        lead = h[:, :, None] - h[:, None, :] - rho * norms[:, None, None] * dist[None, :, :]
        dominated = (lead > 1e-12).any(axis=1)
        reach = norms[:, None] * (theta * self.config.v_limit + rho * np.linalg.norm(S, axis=1))[None, :]
        slack = (region.b - self.margin)[:, None] - h > reach + 1e-12
        keep = ~(dominated | slack)
        faces = np.flatnonzero(keep.any(axis=1))
        K = int(keep[faces].sum(axis=1).max()) if faces.size else 1
        vertices = np.empty((faces.size, K), dtype=np.int64)
        for row, i in enumerate(faces):
            # Pad with the dropped vertices furthest along a_i: still valid certificates, and not
            # duplicates (repeated blocks make the dual degenerate; Clarabel then stalls more often).
            order = np.argsort(~keep[i], kind="stable")  # kept first, in index order
            rest = order[keep[i].sum() :]
            rest = rest[np.argsort(-h[i, rest], kind="stable")]
            vertices[row] = np.concatenate([order[: keep[i].sum()], rest])[:K]
        if faces.size < region.n_faces:
            region = Polytope._trusted(np.ascontiguousarray(region.A[faces]), np.ascontiguousarray(region.b[faces]))
        return region, vertices

    def _relaxation_point(self, sol) -> AxisResult | None:
        """``(omega_bar / |omega_bar|, N(omega_bar) p_bar)`` from the relaxation's first moments."""
        if sol is None or not np.all(np.isfinite(sol.omega)) or not np.all(np.isfinite(sol.p)):
            return None
        n = float(np.linalg.norm(sol.omega))
        if n < 0.5:
            return None
        w = sol.omega / n
        v = np.linalg.solve(screw_translation_matrix3(w, self.config.theta), sol.p)
        return AxisResult(w, v, math.inf)

    # ------------------------------------------------------------------------------------------
    def axis_data(self, omega: np.ndarray, reference: Pose3D, region: Polytope):
        """``(H, g, c, G, h)``: ``J = v^T H v + 2 g^T v + c``, certificates ``G v <= h``."""
        theta = self.config.theta
        R = screw_rotation3(omega, theta)
        M = screw_translation_matrix3(omega, theta)
        Q_p, Q_R = self.config.Q_p, self.config.Q_R
        p_r = reference.position
        e_R = (R - reference.rotation).reshape(-1, order="F")
        QM = Q_p @ M
        H, g = M.T @ QM, -(QM.T @ p_r)
        c = float(p_r @ Q_p @ p_r + e_R @ Q_R @ e_R)
        G = region.A @ M
        h = region.b - self.margin - self.support(region.A @ R)
        return H, g, c, G, h

    def solve_axis(self, omega: np.ndarray, reference: Pose3D, region: Polytope) -> AxisResult:
        """The exact convex program with ``omega_hat`` fixed."""
        omega = np.asarray(omega, dtype=float)
        H, g, c, G, h = self.axis_data(omega, reference, region)
        vl = self.config.v_limit
        if self.planar:
            # v_z = 0: the planar controller's exact 2-D QP on (v_x, v_y).
            v2, f = solve_qp2(H[:2, :2], g[:2], G[:, :2], h - FEASIBILITY_SHRINK, vl, 0.4 * FEASIBILITY_SHRINK)
            if v2 is None:
                return AxisResult(omega, None, math.inf)
            v = np.array([v2[0], v2[1], 0.0])
        else:
            v = solve_qp3(H, g, G, h - QP_SHRINK, vl * (1.0 - QP_SHRINK))
            if v is not None:
                n = float(np.linalg.norm(v))
                if n > vl:  # interior-point residual on the speed limit
                    v *= vl / n
            if v is None or np.any(G @ v > h):
                return AxisResult(omega, None, math.inf)
        return AxisResult(omega, v, float(v @ H @ v + 2.0 * g @ v + c))

    def _polish(self, start: AxisResult, reference: Pose3D, region: Polytope) -> AxisResult | None:
        """SLSQP on ``(omega_hat, v_hat)`` with ``|omega_hat| = 1`` from a sphere candidate; the
        polished axis then gets its exact convex program.

        The optimum often sits where the certified set of ``v_hat`` shrinks to a point (the
        largest rotation that still fits), so the faces are pulled in by ``POLISH_BACKOFF``
        (then 100x that): the polished axis keeps a sliver of certified set for its program."""
        for backoff in (POLISH_BACKOFF, 100.0 * POLISH_BACKOFF):
            w = self._slsqp(start, reference, region, backoff)
            if w is None:
                return None
            result = self.solve_axis(w, reference, region)
            if result.v_hat is not None:
                return result
        return None

    def polish_problem(self, reference: Pose3D, region: Polytope, backoff: float) -> dict:
        """The polish's smooth program in ``x = (omega_hat, v_hat)``: ``fun`` (``J``), the
        inequalities ``ineq(x) >= 0`` (faces pulled in by ``backoff``, then ``v_limit^2 - |v|^2``)
        and the equality ``|omega_hat|^2 - 1``, each with its Jacobian (``None`` for general
        shapes, whose support is a max over boundary points; SLSQP then differences it).

        ``R = I + sin(theta) K + (1 - cos(theta)) K^2`` and ``p = M v`` with
        ``M = theta I + (1 - cos(theta)) K + (theta - sin(theta)) K^2``, ``K = [omega_hat]``, so
        with ``E_i = [e_i]``: ``dK^2 / d omega_i = E_i K + K E_i``. Polyhedra get one inequality
        per face and vertex, ``b - a^T (R s_k + p)`` (smooth, unlike the max over vertices);
        ellipsoids ``b - a^T p - |E R^T a|``."""
        theta, vl = self.config.theta, self.config.v_limit
        Q_p, Q_R = self.config.Q_p, self.config.Q_R
        p_r, r_r = reference.position, reference.rotation.reshape(-1, order="F")
        A, b = region.A, region.b - self.margin - backoff
        s, c1 = math.sin(theta), 1.0 - math.cos(theta)
        pts = self._polish_points
        E2 = np.asarray(self.robot.semi_axes) ** 2 if isinstance(self.robot, Ellipsoid) else None
        gens = np.stack([hat(e) for e in np.eye(3)])  # E_i
        I3 = np.eye(3)

        def parts(x):
            K = hat(x[:3])
            K2 = K @ K
            R = I3 + s * K + c1 * K2
            M = theta * I3 + c1 * K + (theta - s) * K2
            return K, R, M

        def derivatives(K):
            dK2 = gens @ K + K @ gens  # (3, 3, 3): d K^2 / d omega_i
            return s * gens + c1 * dK2, c1 * gens + (theta - s) * dK2  # dR_i, dM_i

        def fun(x):
            _, R, M = parts(x)
            e_p, e_R = M @ x[3:] - p_r, R.reshape(-1, order="F") - r_r
            return float(e_p @ Q_p @ e_p + e_R @ Q_R @ e_R)

        def jac(x):
            K, R, M = parts(x)
            dR, dM = derivatives(K)
            v = x[3:]
            e_p, e_R = M @ v - p_r, R.reshape(-1, order="F") - r_r
            g_p, g_R = 2.0 * Q_p @ e_p, 2.0 * Q_R @ e_R
            d_omega = (dM @ v) @ g_p + dR.transpose(0, 2, 1).reshape(3, 9) @ g_R  # vec_F(dR_i)
            return np.concatenate([d_omega, M.T @ g_p])

        def ineq(x):
            _, R, M = parts(x)
            p = M @ x[3:]
            if E2 is not None:
                faces = b - A @ p - np.sqrt(((A @ R) ** 2 * E2).sum(axis=1))
            elif isinstance(self.robot, Polyhedron):
                faces = (b[:, None] - (A @ R) @ pts.T - (A @ p)[:, None]).reshape(-1)
            else:
                faces = b - A @ p - (A @ R @ pts.T).max(axis=1)
            return np.concatenate([faces, [vl * vl - x[3:] @ x[3:]]])

        def ineq_jac(x):
            K, R, M = parts(x)
            dR, dM = derivatives(K)
            v = x[3:]
            AM = A @ M
            d_p = np.einsum("fj,ijl,l->fi", A, dM, v)  # a_f^T dM_i v
            if E2 is not None:
                u = A @ R  # rows u_f^T = a_f^T R
                h = np.sqrt((u**2 * E2).sum(axis=1))
                d_h = np.einsum("fl,l,fj,ijl->fi", u, E2, A, dR) / h[:, None]
                rows = np.hstack([-(d_p + d_h), -AM])
            else:
                d_R = np.einsum("fj,ijl,kl->fki", A, dR, pts)  # a_f^T dR_i s_k
                n_f, n_k = A.shape[0], pts.shape[0]
                d_omega = -(d_R + d_p[:, None, :]).reshape(n_f * n_k, 3)
                rows = np.hstack([d_omega, -np.repeat(AM, n_k, axis=0)])
            return np.vstack([rows, np.concatenate([np.zeros(3), -2.0 * v])])

        smooth = E2 is not None or isinstance(self.robot, Polyhedron)
        return {
            "fun": fun,
            "jac": jac,
            "ineq": ineq,
            "ineq_jac": ineq_jac if smooth else None,
            "eq": lambda x: x[:3] @ x[:3] - 1.0,
            "eq_jac": lambda x: np.concatenate([2.0 * x[:3], np.zeros(3)]),
        }

    def _slsqp(self, start: AxisResult, reference: Pose3D, region: Polytope, backoff: float) -> np.ndarray | None:
        prob = self.polish_problem(reference, region, backoff)
        analytic = self.analytic_polish and prob["ineq_jac"] is not None
        ineq = {"type": "ineq", "fun": prob["ineq"]}
        eq = {"type": "eq", "fun": prob["eq"]}
        if analytic:
            ineq["jac"], eq["jac"] = prob["ineq_jac"], prob["eq_jac"]
        elif isinstance(self.robot, Polyhedron):  # the previous form: the max over the vertices
            n_f, n_k = region.n_faces, self._polish_points.shape[0]
            full = prob["ineq"]

            def ineq_max(x):
                g = full(x)
                return np.concatenate([g[:-1].reshape(n_f, n_k).min(axis=1), g[-1:]])

            ineq["fun"] = ineq_max
        x0 = np.concatenate([start.omega, start.v_hat])
        try:
            res = minimize(
                prob["fun"],
                x0,
                jac=prob["jac"] if analytic else None,
                method="SLSQP",
                constraints=[eq, ineq],
                options={"maxiter": 60, "ftol": 1e-12},
            )
        except (ValueError, np.linalg.LinAlgError):  # pragma: no cover - scipy numerical failure
            return None
        w = res.x[:3]
        n = np.linalg.norm(w)
        if not np.all(np.isfinite(res.x)) or n < 0.5:
            return None
        return w / n


def _meets(r: AxisResult, bound: float) -> bool:
    """``J(r) - bound <= GAP_ABS + GAP_REL |J(r)|``: ``r`` is certified globally optimal."""
    return r.v_hat is not None and r.cost - bound <= GAP_ABS + GAP_REL * abs(r.cost)


def rotation_axis(R: np.ndarray) -> np.ndarray | None:
    """Unit axis ``k`` of ``R = exp(phi [k])`` with ``phi in (0, pi]``, or ``None`` for ``R = I``."""
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    n = np.linalg.norm(w)
    if n > 1e-9:
        return w / n
    if np.trace(R) > 3.0 - 1e-9:
        return None
    # phi = pi: R = 2 k k^T - I.
    k = np.linalg.eigh(0.5 * (R + R.T) + np.eye(3))[1][:, -1]
    return k


def solve_qp3(H: np.ndarray, g: np.ndarray, G: np.ndarray, h: np.ndarray, r: float) -> np.ndarray | None:
    """``min v^T H v + 2 g^T v`` s.t. ``G v <= h``, ``|v| <= r`` in R^3 (Clarabel), or ``None``."""
    m = G.shape[0]
    P = sp.csc_matrix(np.triu(2.0 * H))
    A = sp.csc_matrix(np.vstack([G, np.zeros((1, 3)), -np.eye(3)]))
    bvec = np.concatenate([h, [r], np.zeros(3)])
    st = clarabel.DefaultSettings()
    st.verbose = False
    st.presolve_enable = False
    st.tol_gap_abs = st.tol_gap_rel = st.tol_feas = 1e-10
    solver = clarabel.DefaultSolver(
        P, 2.0 * g, A, bvec, [clarabel.NonnegativeConeT(m), clarabel.SecondOrderConeT(4)], st
    )
    sol = solver.solve()
    if str(sol.status) not in ("Solved", "AlmostSolved"):
        return None
    return np.asarray(sol.x)
