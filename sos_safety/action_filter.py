"""Safety filter core: turn any proposed body twist into a certified one (no gymnasium needed).

The proposed twist ``V = (v_x, v_y, omega_z)`` becomes a reference: the pose it would reach after
``dt``, ``T_r = exp(dt V)`` in the body frame. Then:

1. if holding ``V`` for ``dt`` is itself certified (the start pose and the whole motion lie in
   the free region with the configured margin, checked by :func:`sos_safety.certify.certify_twist`),
   ``V`` passes unchanged: it attains ``J = 0``, the smallest possible cost;
2. otherwise the SOS program (paper eq. add_safety_condition_qm) with reference ``T_r`` returns
   the certified twist closest to ``V`` in the paper's cost ``J``
   (:class:`sos_safety.SafeTwistController`), re-checked independently before it is returned;
3. if no moving command is certified, or the solver fails, the command is the zero twist: the
   robot stays where it is, which is certified whenever it is inside the region now.

With ``certify_sweep`` the program imposes the arc bound of the sweep at the largest speed
(``|v_hat| = v_limit``) so that its faces stay linear, while the check of step 1 uses the
proposal's own speed: the program's certified set is a slightly smaller inner approximation
(by at most ``(v_limit - |v_hat|) theta^2 / 2`` metres per face, 0.1 mm at 50 Hz), so the
returned command is optimal over that set, not over everything the check accepts.

A 3D robot (:class:`~sos_safety.Box`, :class:`~sos_safety.Ellipsoid`, ...) is filtered the same
way with twists ``(omega_x, omega_y, omega_z, v_x, v_y, v_z)``, ``T_r = exp(dt V)`` on SE(3) and the
SE(3) program; with ``certify_sweep`` the whole helix of every command is certified from its end
pose's margin (:func:`sos_safety.certify.certify_twist`).

Step 1 matters for filtering: the screw set of the program only contains yaw rates ``0`` and
``+-omega_max``, so without it every proposal with another yaw rate would be changed even in
open space. ``pass_through=False`` disables it (every command then comes from the program).
"""

from __future__ import annotations

import logging
import math
import time
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from .certify import certify, certify_twist, certify_twists, se2_exp_batch, start_margins
from .controller import ControllerConfig, SafeTwistController, Solution, _trusted
from .exceptions import InputError
from .geometry import Polytope, Shape
from .kinematics import se2_exp
from .kinematics3d import se3_exp

logger = logging.getLogger(__name__)

#: Values of :attr:`FilterResult.status`.
FILTER_STATUSES = ("passed", "optimal", "fallback", "stopped", "unsafe_start", "failed")


@dataclass(frozen=True, eq=False)
class FilterResult:
    """What the safety filter did with one proposed twist.

    Attributes:
        action: the twist to execute ``(v_x, v_y, omega_z)`` (3D: ``(omega, v)``), float64.
        proposed: the proposal after clipping to the action bounds (if any were given).
        active: the filter changed the command (``action != proposed``).
        correction: Euclidean norm of ``action - proposed``.
        certified: the independent geometric check passed for ``action`` (for the zero twist:
            the robot is inside the region now).
        status: ``"passed"`` (the proposal was certified as is), ``"optimal"`` / ``"fallback"``
            (the program's command, see :class:`sos_safety.Solution`), ``"stopped"`` (no moving
            command is certified: zero twist), ``"unsafe_start"`` (the robot is not inside the
            region: zero twist, ``certified`` False), ``"failed"`` (the solver raised: zero twist).
        solve_time: wall time of the whole filter call, seconds.
        margin: certification margin of ``action`` in metres.
        solution: the controller's :class:`~sos_safety.Solution` when the program ran, else None.
    """

    action: np.ndarray
    proposed: np.ndarray
    active: bool
    correction: float
    certified: bool
    status: str
    solve_time: float
    margin: float
    solution: Solution | None = None

    @property
    def failed(self) -> bool:
        return self.status == "failed"


def _as_twist(twist: object, dim: int = 2) -> np.ndarray:
    n, names = (3, "(v_x, v_y, omega_z)") if dim == 2 else (6, "(omega_x, omega_y, omega_z, v_x, v_y, v_z)")
    try:
        a = np.array(twist, dtype=float).reshape(-1)  # a copy: results must not alias the caller's buffer
    except (TypeError, ValueError) as exc:
        raise InputError(f"twist must be a numeric {names}, got {twist!r}") from exc
    if a.shape != (n,):
        raise InputError(f"twist must have shape ({n},) = {names}, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"twist contains NaN or inf: {a}")
    return a


class ActionCertifier:
    """Certifies proposed twists for one robot and configuration (build once, call each step).

    Args:
        robot: the robot shape ``A`` in its body frame.
        config: the controller settings; ``config.dt`` is the period the command is held for.
        pass_through: let a proposal whose own motion is certified through unchanged (see the
            module docstring).
        low, high: optional action bounds; proposals are clipped to them component-wise first,
            as the environment would clip them.
    """

    def __init__(
        self,
        robot: Shape,
        config: ControllerConfig | None = None,
        *,
        pass_through: bool = True,
        low: np.ndarray | None = None,
        high: np.ndarray | None = None,
    ):
        self.controller = SafeTwistController(robot, config)
        self.robot, self.config = self.controller.robot, self.controller.config
        self.dim = self.robot.dim
        n = 3 if self.dim == 2 else 6
        self.pass_through = bool(pass_through)
        self.low = None if low is None else np.asarray(low, dtype=float).reshape(n)
        self.high = None if high is None else np.asarray(high, dtype=float).reshape(n)
        cfg = self.config
        self._substeps = cfg.sweep_substeps if cfg.certify_sweep else None

    def __call__(self, region: Polytope, twist: object) -> FilterResult:
        t0 = time.perf_counter()
        a = _as_twist(twist, self.dim)
        if self.low is not None:
            a = np.maximum(a, self.low)
        if self.high is not None:
            a = np.minimum(a, self.high)
        if not isinstance(region, Polytope):
            raise InputError(f"region must be a sos_safety.Polytope, got {type(region).__name__}")
        try:
            return self._filter(region, a, t0)
        except Exception:  # a filter never crashes the control loop
            logger.exception("safety filter failed; commanding the zero twist")
            try:
                start = certify(self.robot, region)
                certified, margin = start.contained, start.margin
            except Exception:
                certified, margin = False, -math.inf
            return self._result(np.zeros_like(a), a, certified, "failed", t0, margin, None)

    def _filter(self, region: Polytope, a: np.ndarray, t0: float) -> FilterResult:
        cfg = self.config
        start = certify(self.robot, region)
        if self.pass_through and start.contained:
            cert = certify_twist(self.robot, region, a, cfg.dt, self._substeps)
            if cert.contained and cert.margin >= cfg.margin:
                return self._result(a, a, True, "passed", t0, cert.margin, None)
        # The start is certified once per step: the program reuses it.
        reference = se2_exp(a, cfg.dt) if self.dim == 2 else se3_exp(a, cfg.dt)
        sol = self.controller._solve_from(reference, region, start, t0)
        status = "failed" if "error" in sol.extras else sol.status
        return self._result(sol.twist, a, sol.certified, status, t0, sol.margin, sol)

    def certify_batch(self, regions, twists) -> list[FilterResult]:
        """:meth:`__call__` for ``N`` regions and proposals ``(N, 3)`` at once, with the same
        results (``solve_time`` aside: the batch's wall time divided by ``N``).

        The starts and the proposals' own motions are certified in one vectorized check each
        (:func:`sos_safety.certify.certify_twists`); the proposals that do not pass go to one
        :meth:`SafeTwistController.solve_batch`-style vectorized solve. If anything in the batch
        raises, every proposal is filtered alone by :meth:`__call__` (which never raises past
        its input checks), so one bad scenario cannot stop the others.

        Raises:
            InputError: a twist is not three finite numbers, a region is not a planar
                :class:`Polytope`, or the counts differ.
        """
        t0 = time.perf_counter()
        regions = list(regions)
        try:
            arr = np.array(twists, dtype=float)
        except (TypeError, ValueError) as exc:
            raise InputError(f"twists must be numeric, shape (N, 3), got {twists!r}") from exc
        n = 3 if self.dim == 2 else 6
        if arr.ndim != 2 or arr.shape[1] != n:
            raise InputError(f"twists must have shape (N, {n}), one twist per row, got shape {arr.shape}")
        if arr.shape[0] != len(regions):
            raise InputError(f"certify_batch got {arr.shape[0]} twists but {len(regions)} regions")
        if self.dim == 3:  # the 3D program is not vectorized: one call each
            return [self(region, a) for region, a in zip(regions, arr, strict=True)]
        bad = ~np.isfinite(arr).all(axis=1)
        if bad.any():
            _as_twist(arr[int(np.argmax(bad))])  # raises the error of __call__ for the first bad row
        if self.low is not None:  # arr is a copy: the rows never alias the caller's buffer
            arr = np.maximum(arr, self.low)
        if self.high is not None:
            arr = np.minimum(arr, self.high)
        props = list(arr)
        for k, region in enumerate(regions):
            if not isinstance(region, Polytope) or region.dim != 2:
                raise InputError(f"regions[{k}] must be a planar sos_safety.Polytope, got {region!r}")
        if not regions:
            return []
        try:
            results = self._filter_batch(regions, arr, t0)
        except Exception:  # a filter never crashes the control loop: filter each alone instead
            logger.exception("batched safety filter failed; filtering the proposals one by one")
            return [self(region, a) for region, a in zip(regions, props, strict=True)]
        per = (time.perf_counter() - t0) / len(regions)
        for r in results:
            object.__setattr__(r, "solve_time", per)  # frozen: set once, before it is returned
        return results

    def _filter_batch(self, regions: list[Polytope], P: np.ndarray, t0: float) -> list[FilterResult]:
        """:meth:`certify_batch` after validation; ``P (N, 3)``: the clipped proposals."""
        cfg = self.config
        ctrl = self.controller
        props = list(P)
        A, b = ctrl._stack_regions(regions)
        fast = ctrl._fast is not None  # the compiled planar path (exact support tables)
        if fast:  # the start certificates by the compiled check (sos_safety.certify.start_margins)
            start_margin, _ = start_margins(self.robot, A, b)
            starts = None
        else:
            starts = ctrl._start_certificates(A, b)
            start_margin = np.array([s.margin for s in starts])
        passed = np.zeros(len(regions), dtype=bool)
        margins = np.full(len(regions), np.nan)
        if self.pass_through:
            idx = np.flatnonzero(start_margin >= 0.0)
            if len(idx):
                margins[idx], _ = certify_twists(self.robot, A[idx], b[idx], P[idx], cfg.dt, self._substeps)
                passed = (margins >= 0.0) & (margins >= cfg.margin)
        rest = np.flatnonzero(~passed)
        sols = None
        if len(rest) and fast:  # the references exp(dt V) of the proposals, one compiled solve for all
            V = P[rest]
            _, p = se2_exp_batch(V[:, :2], V[:, 2], np.full(len(rest), float(cfg.dt)))  # as se2_exp
            xyy = np.column_stack([p, V[:, 2] * cfg.dt])
            sols = ctrl._solve_batch_fast(xyy, A[rest], b[rest], start_margin[rest], t0)
            if sols is None:  # the compiled solve raised: the numpy path below
                starts = ctrl._start_certificates(A, b)
        if len(rest) and sols is None:
            ks = rest.tolist()
            refs = [se2_exp(props[k], cfg.dt) for k in ks]
            if ctrl.method == "branch":
                sols = ctrl._solve_batch_from(refs, A[rest], b[rest], [starts[k] for k in ks], t0)
            else:  # the moment relaxation is not vectorized
                sols = [ctrl._solve_from(r, regions[k], starts[k], t0) for r, k in zip(refs, ks, strict=True)]
        # the results, with the corrections |action - proposed| of all proposals at once
        actions = list(props)
        for k, sol in zip(rest.tolist(), sols or (), strict=True):
            actions[k] = np.asarray(sol.twist, dtype=float)
        D = np.array(actions) - P
        corrections = np.sqrt((D * D).sum(axis=1)).tolist()
        by_k = dict(zip(rest.tolist(), sols or (), strict=True))
        out = []
        for k, (proposed, action, correction) in enumerate(zip(props, actions, corrections, strict=True)):
            sol = by_k.get(k)
            if sol is None:
                out.append(self._result(action, proposed, True, "passed", t0, margins[k], None, correction))
            else:
                status = "failed" if "error" in sol.extras else sol.status
                out.append(self._result(action, proposed, sol.certified, status, t0, sol.margin, sol, correction))
        return out

    @staticmethod
    def _result(action, proposed, certified, status, t0, margin, solution, correction=None) -> FilterResult:
        action = np.asarray(action, dtype=float)
        if correction is None:
            d = action - proposed
            correction = math.sqrt(d.dot(d))  # np.linalg.norm of a vector, without its dispatch
        return _trusted(
            FilterResult,
            {
                "action": action,
                "proposed": proposed,
                "active": bool(correction > 0.0),
                "correction": correction,
                "certified": bool(certified),
                "status": status,
                "solve_time": time.perf_counter() - t0,
                "margin": float(margin),
                "solution": solution,
            },
        )


_CACHE: OrderedDict[tuple[int, int, bool], ActionCertifier] = OrderedDict()
_CACHE_SIZE = 8


def certify_action(
    robot: Shape,
    region: Polytope,
    twist: object,
    config: ControllerConfig | None = None,
    *,
    pass_through: bool = True,
) -> FilterResult:
    """Certified twist closest to ``twist`` for ``robot`` in ``region`` (both in the body frame).

    The functional form of :class:`ActionCertifier`, for users without gymnasium. The compiled
    controller is cached per ``(robot, config)`` object pair, so calling this every control step
    with the same robot and config costs one filter step, not a controller build.

    Raises:
        InputError: the twist is not three finite numbers, or ``region`` is not a Polytope.
    """
    key = (id(robot), id(config), bool(pass_through))
    certifier = _CACHE.get(key)
    # The cache holds the objects, so their ids cannot be reused while an entry lives.
    if certifier is None or certifier.robot is not robot or (config is not None and certifier.config is not config):
        certifier = ActionCertifier(robot, config, pass_through=pass_through)
        _CACHE[key] = certifier
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    else:
        _CACHE.move_to_end(key)
    return certifier(region, twist)
