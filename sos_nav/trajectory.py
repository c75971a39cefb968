"""Time-parametrized SE(2) reference trajectories for scripted trajectory tracking.

A :class:`ReferenceTrajectory` is a list of timed poses ``(t_i, x_i, y_i, yaw_i)`` with strictly
increasing times. Between two consecutive samples the reference moves with the constant body twist
that takes one sample to the next (a screw motion on SE(2)):

    pose(t) = pose_i * exp(s * log(pose_i^-1 * pose_{i+1})),    s = (t - t_i) / (t_{i+1} - t_i),

so straight segments stay straight, circular arcs driven at a constant twist are reproduced exactly,
and the rotation always takes the short way (the relative yaw is wrapped to ``[-pi, pi)``; a relative
rotation of exactly pi is ambiguous and goes clockwise). Before the first sample and after the last one
the reference holds the first / last pose.

Yaw convention: the stored yaws are kept as given (wrapped or not). Within a segment the sampled yaw
is ``yaw_i + s * wrap(yaw_{i+1} - yaw_i)``: continuous, starting from the stored yaw of the segment's
first sample, and not wrapped. Compare yaws with a wrapped difference.

Sources: :meth:`ReferenceTrajectory.from_csv` (header ``t,x,y,yaw`` in any order),
:meth:`ReferenceTrajectory.from_numpy` (``(N, 4)`` array or ``.npy`` file with columns
``(x, y, yaw, t)``), :meth:`ReferenceTrajectory.load` (by suffix) and
:meth:`ReferenceTrajectory.from_path` (a polyline driven at constant speed).
"""

from __future__ import annotations

import csv
import logging
import math
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from sos_safety import InputError, Pose2D

logger = logging.getLogger(__name__)

__all__ = ["CSV_COLUMNS", "NUMPY_COLUMNS", "ReferenceTrajectory"]

#: Columns a trajectory CSV must have (any order, case-insensitive); :meth:`ReferenceTrajectory.to_csv` order.
CSV_COLUMNS: tuple[str, ...] = ("t", "x", "y", "yaw")
#: Column order of the ``(N, 4)`` arrays read by :meth:`ReferenceTrajectory.from_numpy`.
NUMPY_COLUMNS: tuple[str, ...] = ("x", "y", "yaw", "t")

_POSE_NAMES = ("x", "y", "yaw")
#: Below this rotation angle (rad) the series expansions of sin(phi)/phi and (1 - cos(phi))/phi are used.
_SMALL_ANGLE = 1e-9


# --------------------------------------------------------------------------------------------
# SE(2) exp / log, vectorized over segments (sos_safety.se2_exp / se2_log are the scalar forms)
# --------------------------------------------------------------------------------------------
def _wrap(a: np.ndarray) -> np.ndarray:
    """Wrap angles to ``[-pi, pi)`` (same convention as :func:`sos_safety.geometry.wrap_angle`)."""
    return (np.asarray(a, dtype=float) + math.pi) % (2.0 * math.pi) - math.pi


def _ab(phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``a = sin(phi) / phi`` and ``b = (1 - cos(phi)) / phi``, with the small-angle series near 0."""
    phi = np.asarray(phi, dtype=float)
    small = np.abs(phi) < _SMALL_ANGLE
    safe = np.where(small, 1.0, phi)
    a = np.where(small, 1.0 - phi * phi / 6.0, np.sin(safe) / safe)
    # 2 sin^2(phi / 2) == 1 - cos(phi), without the cancellation for small phi.
    b = np.where(small, phi / 2.0, 2.0 * np.sin(safe / 2.0) ** 2 / safe)
    return a, b


def _se2_log_many(rel: np.ndarray) -> np.ndarray:
    """Unit-time body twists ``(vx, vy, omega)`` with ``exp(xi) = rel`` for poses ``rel`` of shape ``(M, 3)``.

    ``omega`` is the wrapped yaw and ``v = V(omega)^-1 t`` with
    ``V(theta) = (1 / theta) [[sin theta, -(1 - cos theta)], [1 - cos theta, sin theta]] = a I + b J``.
    """
    rel = np.asarray(rel, dtype=float).reshape(-1, 3)
    theta = _wrap(rel[:, 2])
    a, b = _ab(theta)
    det = a * a + b * b  # = 2 (1 - cos theta) / theta^2 > 0 for |theta| <= pi
    x, y = rel[:, 0], rel[:, 1]
    vx = (a * x + b * y) / det
    vy = (-b * x + a * y) / det
    return np.column_stack([vx, vy, theta])


def _se2_log(pose: Pose2D) -> np.ndarray:
    """The body twist ``(vx, vy, omega)`` that reaches ``pose`` from the identity in unit time."""
    return _se2_log_many(pose.as_array()[None, :])[0]


def _se2_exp_local(xi: np.ndarray, s: np.ndarray) -> np.ndarray:
    """``exp(s * xi)`` as ``(M, 3)`` poses for twists ``xi`` ``(M, 3)`` and fractions ``s`` ``(M,)``."""
    phi = xi[:, 2] * s
    a, b = _ab(phi)
    x = (a * xi[:, 0] - b * xi[:, 1]) * s
    y = (b * xi[:, 0] + a * xi[:, 1]) * s
    return np.column_stack([x, y, phi])


# --------------------------------------------------------------------------------------------
# Validation helpers
# --------------------------------------------------------------------------------------------
def _num(value: float) -> str:
    return repr(float(value))


def _nonfinite(value: float, name: str) -> str:
    return f"NaN in {name}" if math.isnan(value) else f"non-finite value {value} in {name}"


def _check_samples(
    t: np.ndarray, poses: np.ndarray, label: Callable[[int], str], prev_label: Callable[[int], str]
) -> None:
    """Finite values and strictly increasing times; ``label(i)`` names sample ``i`` in error messages."""
    columns = {"t": t, "x": poses[:, 0], "y": poses[:, 1], "yaw": poses[:, 2]}
    bad_rows = ~np.isfinite(t) | ~np.all(np.isfinite(poses), axis=1)
    if np.any(bad_rows):
        i = int(np.argmax(bad_rows))
        name = next(n for n, col in columns.items() if not math.isfinite(col[i]))
        raise InputError(f"{label(i)}: {_nonfinite(float(columns[name][i]), name)}")
    not_after = np.diff(t) <= 0.0
    if np.any(not_after):
        i = int(np.argmax(not_after)) + 1
        raise InputError(f"{label(i)}: time {_num(t[i])} s is not after {prev_label(i - 1)}'s {_num(t[i - 1])} s")


def _as_float_array(value: object, what: str) -> np.ndarray:
    try:
        return np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{what} must be a numeric array") from exc


def _finite_scalar(value: object, what: str) -> float:
    try:
        out = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise InputError(f"{what} must be a real number, got {value!r}") from exc
    if not math.isfinite(out):
        raise InputError(f"{what} must be finite, got {out}")
    return out


# --------------------------------------------------------------------------------------------
# The trajectory
# --------------------------------------------------------------------------------------------
class ReferenceTrajectory:
    """Timed SE(2) reference: ``t`` ``(N,)`` seconds, strictly increasing, and ``poses`` ``(N, 3)`` (x, y, yaw).

    Immutable: the arrays are stored as read-only copies. Between samples the pose follows the constant
    body twist joining them (see the module docstring); outside ``[t0, t_end]`` it is clamped.
    """

    __slots__ = ("_t", "_poses", "_dt", "_xi")

    def __init__(self, t: Sequence[float] | np.ndarray, poses: Sequence[Sequence[float]] | np.ndarray) -> None:
        t_arr = _as_float_array(t, "t")
        p_arr = _as_float_array(poses, "poses")
        if t_arr.ndim != 1:
            raise InputError(f"t must have shape (N,), got {t_arr.shape}")
        if p_arr.ndim != 2 or p_arr.shape[1] != 3:
            raise InputError(f"poses must have shape (N, 3) with columns (x, y, yaw), got {p_arr.shape}")
        if p_arr.shape[0] != t_arr.shape[0]:
            raise InputError(f"t has {t_arr.shape[0]} samples but poses has {p_arr.shape[0]}")
        if t_arr.shape[0] < 2:
            raise InputError(f"a reference trajectory needs at least 2 samples, got {t_arr.shape[0]}")
        _check_samples(t_arr, p_arr, lambda i: f"sample {i}", lambda i: "the previous sample")
        self._init_checked(t_arr, p_arr)

    def _init_checked(self, t: np.ndarray, poses: np.ndarray) -> None:
        t.setflags(write=False)
        poses.setflags(write=False)
        self._t = t
        self._poses = poses
        self._dt = np.diff(t)
        # Relative pose pose_i^-1 pose_{i+1}, then its unit-time log.
        yaw0 = poses[:-1, 2]
        c, s = np.cos(yaw0), np.sin(yaw0)
        d = poses[1:, :2] - poses[:-1, :2]
        rel = np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], poses[1:, 2] - yaw0])
        self._xi = _se2_log_many(rel)

    @classmethod
    def _trusted(cls, t: np.ndarray, poses: np.ndarray) -> ReferenceTrajectory:
        """Build from arrays already validated (shapes, finiteness, monotone time)."""
        obj = cls.__new__(cls)
        obj._init_checked(np.array(t, dtype=float), np.array(poses, dtype=float))
        return obj

    # ---------------------------------------------------------------- constructors
    @classmethod
    def from_csv(cls, path: str | Path) -> ReferenceTrajectory:
        """Read a CSV whose header names the columns ``t, x, y, yaw`` (any order, case-insensitive).

        Lines starting with ``#`` are comments and blank lines at the end are ignored; both still count
        for the 1-based line numbers used in error messages.
        """
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8-sig")
        except OSError as exc:
            raise InputError(f"{path}: cannot read trajectory CSV ({exc})") from exc
        lines = text.splitlines()
        # Content lines: (1-based line number, text), comments dropped, trailing blank lines dropped.
        content = [(n, line) for n, line in enumerate(lines, start=1) if not line.lstrip().startswith("#")]
        while content and not content[-1][1].strip():
            content.pop()
        if not content:
            raise InputError(f"{path}: empty trajectory CSV; expected a header row {','.join(CSV_COLUMNS)}")
        header_no, header_line = content[0]
        if not header_line.strip():
            raise InputError(f"{path}: line {header_no}: blank line where the header row was expected")
        names = [name.strip().lower() for name in next(csv.reader([header_line]))]
        duplicated = sorted({n for n in names if names.count(n) > 1})
        if duplicated:
            raise InputError(f"{path}: line {header_no}: duplicated column(s) {', '.join(duplicated)}")
        missing = [c for c in CSV_COLUMNS if c not in names]
        extra = [n for n in names if n not in CSV_COLUMNS]
        if missing or extra:
            parts = []
            if missing:
                parts.append(f"missing column(s) {', '.join(missing)}")
            if extra:
                parts.append(f"unexpected column(s) {', '.join(repr(n) for n in extra)}")
            raise InputError(
                f"{path}: line {header_no}: {'; '.join(parts)} (the header must name exactly {', '.join(CSV_COLUMNS)})"
            )
        rows = content[1:]
        if not rows:
            raise InputError(f"{path}: the trajectory CSV has a header but no data rows")
        order = [names.index(c) for c in CSV_COLUMNS]
        data = np.empty((len(rows), 4))
        for k, (n, line) in enumerate(rows):
            if not line.strip():
                raise InputError(f"{path}: line {n}: blank line inside the data")
            fields = next(csv.reader([line]))
            if len(fields) != len(names):
                raise InputError(f"{path}: line {n}: expected {len(names)} fields, got {len(fields)}")
            for j, col in enumerate(order):
                raw = fields[col].strip()
                try:
                    value = float(raw)
                except ValueError:
                    raise InputError(f"{path}: line {n}: {CSV_COLUMNS[j]} {raw!r} is not a number") from None
                if not math.isfinite(value):
                    raise InputError(f"{path}: line {n}: {_nonfinite(value, CSV_COLUMNS[j])}")
                data[k, j] = value
        if len(rows) < 2:
            raise InputError(f"{path}: a reference trajectory needs at least 2 data rows, got 1 (line {rows[0][0]})")
        line_nos = [n for n, _ in rows]
        _check_samples(
            data[:, 0], data[:, 1:], lambda i: f"{path}: line {line_nos[i]}", lambda i: f"line {line_nos[i]}"
        )
        logger.debug("read %d trajectory samples from %s", len(rows), path)
        return cls._trusted(data[:, 0], data[:, 1:])

    @classmethod
    def from_numpy(cls, array_or_path: np.ndarray | str | Path) -> ReferenceTrajectory:
        """From an ``(N, 4)`` array with columns ``(x, y, yaw, t)`` in that order, or a ``.npy`` file holding one.

        Note the column order differs from the CSV's: time is the *last* column here.
        """
        where = ""
        if isinstance(array_or_path, str | Path):
            path = Path(array_or_path)
            where = f"{path}: "
            try:
                raw = np.load(path, allow_pickle=False)
            except (OSError, ValueError) as exc:
                raise InputError(f"{path}: cannot read .npy trajectory ({exc})") from exc
        else:
            raw = array_or_path
        arr = _as_float_array(raw, f"{where}trajectory array")
        if arr.ndim != 2 or arr.shape[1] != 4:
            raise InputError(f"{where}expected an (N, 4) array with columns (x, y, yaw, t), got shape {arr.shape}")
        if arr.shape[0] < 2:
            raise InputError(f"{where}a reference trajectory needs at least 2 rows, got {arr.shape[0]}")
        t, poses = arr[:, 3], arr[:, :3]
        _check_samples(t, poses, lambda i: f"{where}row {i}", lambda i: f"row {i}")
        logger.debug("read %d trajectory samples from %s", arr.shape[0], where.rstrip(": ") or "an array")
        return cls._trusted(t, poses)

    @classmethod
    def load(cls, path: str | Path) -> ReferenceTrajectory:
        """Read a ``.csv`` (:meth:`from_csv`) or ``.npy`` (:meth:`from_numpy`) file, by suffix."""
        path = Path(path)
        suffix = path.suffix.lower()
        if suffix == ".csv":
            return cls.from_csv(path)
        if suffix == ".npy":
            return cls.from_numpy(path)
        raise InputError(f"{path}: unsupported trajectory file type {path.suffix!r}; expected .csv or .npy")

    @classmethod
    def from_path(
        cls,
        points: Sequence[Sequence[float]] | np.ndarray,
        speed: float,
        t0: float = 0.0,
        yaw: Sequence[float] | np.ndarray | None = None,
        start_yaw: float | None = None,
    ) -> ReferenceTrajectory:
        """Time-parametrize a polyline ``(K, 2)`` driven at a constant ``speed`` (m/s).

        One sample per vertex at ``t0 + cumulative length / speed``. The yaw of each vertex is the direction
        of the segment leaving it (the last vertex keeps the previous segment's heading), unless ``yaw``
        ``(K,)`` gives one per vertex. ``start_yaw`` overrides only the first vertex's yaw. Zero-length
        segments are dropped (a repeated vertex keeps its first occurrence and that one's yaw).

        With headings that change from one segment to the next the screw interpolation between two
        vertices is a circular arc through both (not the straight chord); only with a constant yaw
        (e.g. ``yaw=np.full(K, c)``) does the trajectory follow the polyline exactly at ``speed``.
        """
        pts = _as_float_array(points, "points")
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise InputError(f"points must have shape (K, 2), got {pts.shape}")
        bad = ~np.all(np.isfinite(pts), axis=1)
        if np.any(bad):
            raise InputError(f"points: vertex {int(np.argmax(bad))} is not finite")
        speed = _finite_scalar(speed, "speed")
        if speed <= 0.0:
            raise InputError(f"speed must be > 0 m/s, got {speed}")
        t0 = _finite_scalar(t0, "t0")
        yaws = None
        if yaw is not None:
            yaws = _as_float_array(yaw, "yaw")
            if yaws.shape != (pts.shape[0],):
                raise InputError(f"yaw must have shape ({pts.shape[0]},) (one per vertex), got {yaws.shape}")
            bad_yaw = ~np.isfinite(yaws)
            if np.any(bad_yaw):
                raise InputError(f"yaw: vertex {int(np.argmax(bad_yaw))} is not finite")
        if pts.shape[0] >= 1:
            seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
            keep = np.concatenate([[True], seg > 0.0])
            pts = pts[keep]
            if yaws is not None:
                yaws = yaws[keep]
        if pts.shape[0] < 2:
            raise InputError(f"points must contain at least 2 distinct consecutive vertices, got {pts.shape[0]}")
        d = np.diff(pts, axis=0)
        seg = np.linalg.norm(d, axis=1)
        times = t0 + np.concatenate([[0.0], np.cumsum(seg)]) / speed
        if yaws is None:
            heading = np.arctan2(d[:, 1], d[:, 0])
            yaws = np.concatenate([heading, heading[-1:]])
        if start_yaw is not None:
            yaws = yaws.copy()
            yaws[0] = _finite_scalar(start_yaw, "start_yaw")
        if np.any(np.diff(times) <= 0.0):
            # Segments so short next to t0 that the time does not advance in floating point.
            raise InputError("points: a segment is too short for the time to advance at this t0 and speed")
        return cls._trusted(times, np.column_stack([pts, yaws]))

    # ---------------------------------------------------------------- export
    def to_csv(self, path: str | Path) -> Path:
        """Write ``t,x,y,yaw`` with full (repr) precision, so :meth:`from_csv` reads back the same numbers."""
        path = Path(path)
        rows = ["t,x,y,yaw"]
        rows += [",".join(repr(float(v)) for v in (t, *p)) for t, p in zip(self._t, self._poses, strict=True)]
        path.write_text("\n".join(rows) + "\n", encoding="utf-8")
        logger.debug("wrote %d trajectory samples to %s", len(self), path)
        return path

    def shifted(self, dt: float) -> ReferenceTrajectory:
        """A copy with every time shifted by ``dt`` seconds."""
        dt = _finite_scalar(dt, "dt")
        t = self._t + dt
        if np.any(np.diff(t) <= 0.0):
            raise InputError(f"shifting by {dt} s makes consecutive times equal in floating point")
        return self._trusted(t, self._poses)

    # ---------------------------------------------------------------- queries
    def sample_many(self, times: Sequence[float] | np.ndarray) -> np.ndarray:
        """Poses ``(M, 3)`` (x, y, yaw) at ``times`` ``(M,)``, clamped to the first / last pose outside the range."""
        tq = _as_float_array(times, "times").reshape(-1)
        if not np.all(np.isfinite(tq)):
            raise InputError(f"times: sample {int(np.argmax(~np.isfinite(tq)))} is not finite")
        t = self._t
        idx = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, len(t) - 2)
        s = np.clip((tq - t[idx]) / self._dt[idx], 0.0, 1.0)
        local = _se2_exp_local(self._xi[idx], s)
        base = self._poses[idx]
        c, sn = np.cos(base[:, 2]), np.sin(base[:, 2])
        out = np.column_stack(
            [
                base[:, 0] + c * local[:, 0] - sn * local[:, 1],
                base[:, 1] + sn * local[:, 0] + c * local[:, 1],
                base[:, 2] + local[:, 2],
            ]
        )
        out[tq >= t[-1]] = self._poses[-1]
        return out

    def sample(self, t: float) -> Pose2D:
        """The reference pose at time ``t`` (seconds); exactly the stored sample at a sample time."""
        return Pose2D(*self.sample_many([_finite_scalar(t, "t")])[0])

    def velocity(self, t: float) -> np.ndarray:
        """Body-frame twist ``(vx, vy, omega)`` of the segment containing ``t``; zero outside ``[t0, t_end]``.

        At an interior sample time the segment that starts there is used.
        """
        t = _finite_scalar(t, "t")
        if t < self._t[0] or t > self._t[-1]:
            return np.zeros(3)
        i = int(np.clip(np.searchsorted(self._t, t, side="right") - 1, 0, len(self._t) - 2))
        return self._xi[i] / self._dt[i]

    def path_points(self, spacing: float = 0.05) -> np.ndarray:
        """Interpolated positions ``(M, 2)`` about ``spacing`` metres apart along the arcs, first and last included.

        Each segment is split evenly into ``ceil(arc length / spacing)`` pieces, so consecutive points are at
        most ``spacing`` (to rounding) apart along the path; segments that only rotate add no point.
        """
        spacing = _finite_scalar(spacing, "spacing")
        if spacing <= 0.0:
            raise InputError(f"spacing must be > 0 m, got {spacing}")
        arc = np.linalg.norm(self._xi[:, :2], axis=1)
        times = [self._t[:1]]
        for i, length in enumerate(arc):
            if length <= 0.0:
                continue
            # The 1e-9 keeps rounding noise in the arc length from adding a piece (2.0000000001 / 0.1).
            n = max(1, math.ceil(length / spacing - 1e-9))
            times.append(self._t[i] + self._dt[i] * np.arange(1, n + 1) / n)
        if len(times) == 1:  # rotation only: a single position
            return self._poses[:1, :2].copy()
        pts = self.sample_many(np.concatenate(times))[:, :2]
        pts[-1] = self._poses[-1, :2]
        return pts

    # ---------------------------------------------------------------- properties
    @property
    def t(self) -> np.ndarray:
        """Sample times ``(N,)`` in seconds (read-only)."""
        return self._t

    @property
    def poses(self) -> np.ndarray:
        """Sample poses ``(N, 3)`` (x, y, yaw) (read-only)."""
        return self._poses

    @property
    def positions(self) -> np.ndarray:
        """Sample positions ``(N, 2)`` (a copy)."""
        return self._poses[:, :2].copy()

    @property
    def start(self) -> Pose2D:
        return Pose2D(*self._poses[0])

    @property
    def end(self) -> Pose2D:
        return Pose2D(*self._poses[-1])

    @property
    def t0(self) -> float:
        return float(self._t[0])

    @property
    def t_end(self) -> float:
        return float(self._t[-1])

    @property
    def duration(self) -> float:
        return float(self._t[-1] - self._t[0])

    @property
    def length(self) -> float:
        """Path length in metres: the sum of the screw-motion arc lengths (``|v| dt`` per segment)."""
        return float(np.sum(np.linalg.norm(self._xi[:, :2], axis=1)))

    @property
    def max_speed(self) -> float:
        """Largest translational speed ``|v_xy|`` (m/s) over the segments."""
        return float(np.max(np.linalg.norm(self._xi[:, :2], axis=1) / self._dt))

    def __len__(self) -> int:
        return int(self._t.shape[0])

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ReferenceTrajectory):
            return NotImplemented
        return np.array_equal(self._t, other._t) and np.array_equal(self._poses, other._poses)

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return (
            f"ReferenceTrajectory({len(self)} samples, t = {self.t0:g}..{self.t_end:g} s, "
            f"length {self.length:.3g} m, max speed {self.max_speed:.3g} m/s)"
        )
