"""The exact fast path: one small convex program per screw branch ``w in {-1, 0, 1}``.

The screw constraint ``w^2 (w^2 - 1) = 0`` has exactly three real solutions, so the polynomial
program (paper eq. add_safety_condition_qm) is the minimum of three programs with ``w`` fixed.
With ``w`` fixed, ``R`` is constant and ``p = M(w) v_hat`` is linear, so:

* the cost ``J = (M v - p_r)^T Q_p (M v - p_r) + e_R^T Q_R e_R`` is a convex quadratic in ``v``;
* each face certificate ``c_{B_i}(w, v)^T [x]_1 in QM_2k[f]`` is, by the cone argument in
  :mod:`sos_safety.certificates`, the linear inequality
  ``a_i^T M(w) v <= b_i - h(R(w)^T a_i)`` with ``h`` the quadratic-module support bound;
* ``|v| <= v_limit`` is a disk.

Each branch is solved to its global optimum by :func:`sos_safety.qp2d.solve_qp2`, so the
minimum over branches is the global optimum of the same certified problem that the moment
relaxation approximates, with the same SOS certificates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .certificates import SupportEvaluator
from .certify import sampling_resolution, sweep_margin
from .geometry import Polytope, Pose2D, Shape
from .kinematics import SCREW_W_VALUES, screw_rotation, screw_translation_matrix
from .qp2d import solve_qp2_batch

#: Every face bound is tightened by this much so that commands on a face stay strictly inside.
FEASIBILITY_SHRINK = 1e-9


@dataclass
class BranchProblem:
    """Data of the program for one ``w``: ``min v^T H v + 2 g^T v + c`` s.t. ``G v <= h``, disk."""

    w: int
    G: np.ndarray
    h: np.ndarray
    H: np.ndarray
    g: np.ndarray
    c: float


@dataclass
class BranchResult:
    w: int
    v_hat: np.ndarray | None
    cost: float


class ScrewBranches:
    """Builds and solves the three branch programs for one robot and configuration."""

    def __init__(self, robot: Shape, config, support: SupportEvaluator):
        self.robot = robot
        self.config = config
        self.support = support
        theta = config.theta
        self.v_limit = config.v_limit
        # Sub-step angles at which containment is imposed (only the end pose unless the sweep
        # certificate is on; translations never need sub-steps, the region being convex).
        self._steps: dict[int, list[tuple[np.ndarray, np.ndarray, float]]] = {}
        resolution = sampling_resolution(robot)
        base_margin = config.margin + resolution + FEASIBILITY_SHRINK
        for w in SCREW_W_VALUES:
            n = config.sweep_substeps if (config.certify_sweep and w != 0) else 1
            extra = sweep_margin(robot, self.v_limit, theta, n) if (config.certify_sweep and w) else 0.0
            self._steps[w] = [
                (
                    screw_rotation(w, theta * k / n),
                    screw_translation_matrix(w, theta * k / n),
                    base_margin + extra,
                )
                for k in range(1, n + 1)
            ]
        self.R_end = {w: screw_rotation(w, theta) for w in SCREW_W_VALUES}
        self.M_end = {w: screw_translation_matrix(w, theta) for w in SCREW_W_VALUES}

    def constraints(self, region: Polytope) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """``(G, h)`` of every branch: ``G v <= h`` certifies every face (and sub-step)."""
        A, b = region.A, region.b
        rows = [(w, R, M, margin) for w in SCREW_W_VALUES for (R, M, margin) in self._steps[w]]
        # All directions R^T a_i at once: one call to the support bound per step.
        D = np.concatenate([A @ R for (_, R, _, _) in rows])
        h_all = self.support(D).reshape(len(rows), A.shape[0])
        out: dict[int, tuple[list, list]] = {w: ([], []) for w in SCREW_W_VALUES}
        for (w, _, M, margin), hA in zip(rows, h_all, strict=True):
            out[w][0].append(A @ M)
            out[w][1].append(b - margin - hA)
        return {w: (np.concatenate(G), np.concatenate(h)) for w, (G, h) in out.items()}

    def problems(self, reference: Pose2D, region: Polytope) -> list[BranchProblem]:
        Q_p, Q_R = self.config.Q_p, self.config.Q_R
        p_r = reference.translation
        vec_R_r = reference.rotation.reshape(-1, order="F")
        cons = self.constraints(region)
        out = []
        for w in SCREW_W_VALUES:
            M = self.M_end[w]
            e_R = self.R_end[w].reshape(-1, order="F") - vec_R_r
            QM = Q_p @ M
            out.append(
                BranchProblem(
                    w=w,
                    G=cons[w][0],
                    h=cons[w][1],
                    H=M.T @ QM,
                    g=-(QM.T @ p_r),
                    c=float(p_r @ Q_p @ p_r + e_R @ Q_R @ e_R),
                )
            )
        return out

    def solve(self, reference: Pose2D, region: Polytope) -> list[BranchResult]:
        """Global optimum of each branch (``v_hat is None`` where a branch is infeasible)."""
        probs = self.problems(reference, region)
        # One batched call for the three branches; shorter constraint lists are padded by
        # repeating a row, which changes neither the feasible set nor the candidates' optimum.
        m = max(p.G.shape[0] for p in probs)
        G = np.stack([np.concatenate([p.G, np.repeat(p.G[-1:], m - p.G.shape[0], 0)]) for p in probs])
        h = np.stack([np.concatenate([p.h, np.repeat(p.h[-1:], m - p.h.shape[0])]) for p in probs])
        H = np.stack([p.H for p in probs])
        g = np.stack([p.g for p in probs])
        v, f = solve_qp2_batch(H, g, G, h, self.v_limit, 0.4 * FEASIBILITY_SHRINK)
        return [BranchResult(p.w, v[k] if np.isfinite(f[k]) else None, float(f[k] + p.c)) for k, p in enumerate(probs)]

    @staticmethod
    def max_scale(G: np.ndarray, h: np.ndarray, v: np.ndarray) -> float | None:
        """Largest ``s in [0, 1]`` with ``G (s v) <= h``, or ``None`` (the paper's fallback
        "scale v_hat by an SOS program": with ``w`` fixed the certificates are linear in ``s``)."""
        a = G @ v
        lo, hi = 0.0, 1.0
        pos, neg, zero = a > 0, a < 0, a == 0
        if np.any(h[zero] < 0):
            return None
        if pos.any():
            hi = min(hi, float((h[pos] / a[pos]).min()))
        if neg.any():
            lo = max(lo, float((h[neg] / a[neg]).max()))
        return hi if hi >= lo else None
