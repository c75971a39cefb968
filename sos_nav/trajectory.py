"""Time-parametrized SE(2) reference trajectories for scripted trajectory tracking.

A :class:`ReferenceTrajectory` is a list of timed poses ``(t_i, x_i, y_i, yaw_i)`` with strictly
increasing times. How the reference moves between two consecutive samples is its *interpolation
mode* (``interpolation=``, see :data:`INTERPOLATIONS`); with ``s = (t - t_i) / (t_{i+1} - t_i)``:

``"screw"`` (the default)
    the constant body twist that takes one sample to the next (a screw motion on SE(2)):

        pose(t) = pose_i * exp(s * log(pose_i^-1 * pose_{i+1})),

    so straight segments stay straight and circular arcs driven at a constant twist are reproduced
    exactly. But a segment whose yaw changes by ``theta`` becomes a circular arc that turns by ``theta``:
    sparse waypoints whose yaws change between rows (a corridor leg from yaw 0 to yaw pi/2) give arcs
    that bulge ``chord / 2 * tan(theta / 4)`` off the straight line (21 % of the chord for a quarter
    turn, a semicircle for a half turn). :meth:`ReferenceTrajectory.check_waypoints` warns about it.
``"linear"``
    the position moves on the straight chord at constant speed and the yaw is interpolated on its own:

        p(t) = p_i + s (p_{i+1} - p_i),    yaw(t) = yaw_i + s * wrap(yaw_{i+1} - yaw_i).

``"heading"``
    the position as in ``"linear"``, and on a segment that moves the yaw faces the direction of travel,
    ``atan2(y_{i+1} - y_i, x_{i+1} - x_i)`` (in ``(-pi, pi]``), constant over the segment; a segment that
    does not move (chord at most 1e-9 m) interpolates its stored yaws as in ``"linear"``. So the stored
    yaws are only used for the first and last poses and for turns in place, and the yaw is *discontinuous*
    wherever the direction of travel changes (at every corner, and at ``t0`` / ``t_end`` if the stored
    first / last yaw differs from the first / last heading): a tracking controller then turns as fast as
    it can. :meth:`ReferenceTrajectory.resampled` with ``speed`` replaces each jump by a turn in place.

In every mode the rotation takes the short way (the relative yaw is wrapped to ``[-pi, pi)``; a relative
rotation of exactly pi is ambiguous and goes clockwise), and before the first sample and after the last
one the reference holds the stored first / last pose. At an interior sample time ``t_i`` the pose is the
start of the segment that begins there: the stored sample in ``"screw"`` and ``"linear"`` modes, and
``(x_i, y_i, heading of segment i)`` in ``"heading"`` mode (the stored yaw if that segment does not move).

Yaw convention: the stored yaws are kept as given (wrapped or not). Within a segment the sampled yaw
is ``yaw_i + s * wrap(yaw_{i+1} - yaw_i)`` (``"screw"``, ``"linear"``, and turns in place in ``"heading"``):
continuous, starting from the stored yaw of the segment's first sample, and not wrapped. Compare yaws
with a wrapped difference.

Sources: :meth:`ReferenceTrajectory.from_csv` (header ``t,x,y,yaw`` in any order),
:meth:`ReferenceTrajectory.from_numpy` (``(N, 4)`` array or ``.npy`` file with columns
``(x, y, yaw, t)``), :meth:`ReferenceTrajectory.load` (by suffix) and
:meth:`ReferenceTrajectory.from_path` (a polyline driven at constant speed). The files do not store the
mode: pass ``interpolation=`` again when reading one back. Sparse waypoints can be densified or driven at
a constant speed with :meth:`ReferenceTrajectory.resampled`.
"""

from __future__ import annotations

import csv
import logging
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Literal

import numpy as np

from sos_safety import InputError, Pose2D

logger = logging.getLogger(__name__)

__all__ = ["CSV_COLUMNS", "INTERPOLATIONS", "NUMPY_COLUMNS", "Interpolation", "ReferenceTrajectory"]

#: Columns a trajectory CSV must have (any order, case-insensitive); :meth:`ReferenceTrajectory.to_csv` order.
CSV_COLUMNS: tuple[str, ...] = ("t", "x", "y", "yaw")
#: Column order of the ``(N, 4)`` arrays read by :meth:`ReferenceTrajectory.from_numpy`.
NUMPY_COLUMNS: tuple[str, ...] = ("x", "y", "yaw", "t")

_POSE_NAMES = ("x", "y", "yaw")
#: Below this rotation angle (rad) the series expansions of sin(phi)/phi and (1 - cos(phi))/phi are used.
_SMALL_ANGLE = 1e-9

#: The interpolation modes between samples (see the module docstring); the first is the default.
INTERPOLATIONS: tuple[str, ...] = ("screw", "linear", "heading")
Interpolation = Literal["screw", "linear", "heading"]

#: A segment whose path is at most this long (m) does not move: "heading" mode interpolates its stored yaws,
#: and :meth:`ReferenceTrajectory.resampled` with ``speed`` times it as a turn in place (or drops it).
_STILL = 1e-9
#: A turn at most this large (rad) is no turn for :meth:`ReferenceTrajectory.resampled` with ``speed``.
_STILL_ANGLE = 1e-9
#: :meth:`ReferenceTrajectory.resampled` refuses to make more samples than this (a spacing typo, 1e-9 m).
_MAX_SAMPLES = 10_000_000

#: :meth:`ReferenceTrajectory.check_waypoints`: a screw segment is flagged when it bulges more than this many
#: metres off its chord and more than this fraction of the chord (a relative turn beyond about 0.4 rad).
_BULGE_M = 0.2
_BULGE_FRACTION = 0.05
#: How many flagged segments a warning names before it says "and N more".
_WARN_EXAMPLES = 3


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


def _check_mode(value: object) -> str:
    if not isinstance(value, str) or value not in INTERPOLATIONS:
        valid = ", ".join(repr(m) for m in INTERPOLATIONS)
        raise InputError(f"interpolation must be one of {valid}, got {value!r}")
    return value


def _positive(value: object, what: str, unit: str) -> float:
    out = _finite_scalar(value, what)
    if out <= 0.0:
        raise InputError(f"{what} must be > 0 {unit}, got {out}")
    return out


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

    Immutable: the arrays are stored as read-only copies. Between samples the pose follows the
    ``interpolation`` mode (``"screw"``, the default: the constant body twist joining them; ``"linear"``;
    ``"heading"``; see the module docstring); outside ``[t0, t_end]`` it is clamped.
    """

    __slots__ = ("_t", "_poses", "_mode", "_dt", "_d", "_xi", "_len", "_yaw0", "_dyaw")

    def __init__(
        self,
        t: Sequence[float] | np.ndarray,
        poses: Sequence[Sequence[float]] | np.ndarray,
        *,
        interpolation: Interpolation = "screw",
    ) -> None:
        mode = _check_mode(interpolation)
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
        self._init_checked(t_arr, p_arr, mode)

    def _init_checked(self, t: np.ndarray, poses: np.ndarray, mode: str) -> None:
        t.setflags(write=False)
        poses.setflags(write=False)
        self._t = t
        self._poses = poses
        self._mode = mode
        self._dt = np.diff(t)
        # Per segment: world chord d, path length, and (for the non-screw modes) yaw(s) = yaw0 + s * dyaw.
        d = poses[1:, :2] - poses[:-1, :2]
        self._d = d
        yaw0 = poses[:-1, 2]
        if mode == "screw":
            # Relative pose pose_i^-1 pose_{i+1}, then its unit-time log.
            c, s = np.cos(yaw0), np.sin(yaw0)
            rel = np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], poses[1:, 2] - yaw0])
            self._xi = _se2_log_many(rel)
            self._len = np.linalg.norm(self._xi[:, :2], axis=1)  # arc length |v| (unit time)
            self._yaw0, self._dyaw = yaw0, self._xi[:, 2]
            return
        self._xi = None
        self._len = np.hypot(d[:, 0], d[:, 1])
        dyaw = _wrap(poses[1:, 2] - yaw0)
        if mode == "heading":
            moving = self._len > _STILL
            yaw0 = np.where(moving, np.arctan2(d[:, 1], d[:, 0]), yaw0)
            dyaw = np.where(moving, 0.0, dyaw)
        self._yaw0, self._dyaw = yaw0, dyaw

    @classmethod
    def _trusted(cls, t: np.ndarray, poses: np.ndarray, interpolation: str = "screw") -> ReferenceTrajectory:
        """Build from arrays already validated (shapes, finiteness, monotone time, mode)."""
        obj = cls.__new__(cls)
        obj._init_checked(np.array(t, dtype=float), np.array(poses, dtype=float), interpolation)
        return obj

    def _eval(self, idx: np.ndarray, s: np.ndarray) -> np.ndarray:
        """Poses ``(M, 3)`` at fractions ``s`` ``(M,)`` in ``[0, 1]`` of segments ``idx`` ``(M,)`` (no clamping)."""
        base = self._poses[idx]
        if self._mode == "screw":
            local = _se2_exp_local(self._xi[idx], s)
            c, sn = np.cos(base[:, 2]), np.sin(base[:, 2])
            return np.column_stack(
                [
                    base[:, 0] + c * local[:, 0] - sn * local[:, 1],
                    base[:, 1] + sn * local[:, 0] + c * local[:, 1],
                    base[:, 2] + local[:, 2],
                ]
            )
        d = self._d[idx]
        return np.column_stack(
            [base[:, 0] + s * d[:, 0], base[:, 1] + s * d[:, 1], self._yaw0[idx] + s * self._dyaw[idx]]
        )

    def _locate(self, tq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Segment index (the one starting at a sample time) and fraction in ``[0, 1]`` for each time."""
        t = self._t
        idx = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, len(t) - 2)
        return idx, np.clip((tq - t[idx]) / self._dt[idx], 0.0, 1.0)

    # ---------------------------------------------------------------- constructors
    @classmethod
    def from_csv(cls, path: str | Path, *, interpolation: Interpolation = "screw") -> ReferenceTrajectory:
        """Read a CSV whose header names the columns ``t, x, y, yaw`` (any order, case-insensitive).

        Lines starting with ``#`` are comments and blank lines at the end are ignored; both still count
        for the 1-based line numbers used in error and warning messages. The waypoints are checked with
        :meth:`check_waypoints` (the warnings are logged, naming the lines).
        """
        mode = _check_mode(interpolation)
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
        obj = cls._trusted(data[:, 0], data[:, 1:], mode)
        obj._log_waypoint_warnings(f"{path}: ", "line", line_nos)
        return obj

    @classmethod
    def from_numpy(
        cls, array_or_path: np.ndarray | str | Path, *, interpolation: Interpolation = "screw"
    ) -> ReferenceTrajectory:
        """From an ``(N, 4)`` array with columns ``(x, y, yaw, t)`` in that order, or a ``.npy`` file holding one.

        Note the column order differs from the CSV's: time is the *last* column here. The waypoints are
        checked with :meth:`check_waypoints` (the warnings are logged, naming the 0-based rows).
        """
        mode = _check_mode(interpolation)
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
        obj = cls._trusted(t, poses, mode)
        obj._log_waypoint_warnings(where, "row", range(arr.shape[0]))
        return obj

    @classmethod
    def load(cls, path: str | Path, *, interpolation: Interpolation = "screw") -> ReferenceTrajectory:
        """Read a ``.csv`` (:meth:`from_csv`) or ``.npy`` (:meth:`from_numpy`) file, by suffix (warnings logged)."""
        mode = _check_mode(interpolation)
        path = Path(path)
        suffix = path.suffix.lower()
        if suffix == ".csv":
            return cls.from_csv(path, interpolation=mode)
        if suffix == ".npy":
            return cls.from_numpy(path, interpolation=mode)
        raise InputError(f"{path}: unsupported trajectory file type {path.suffix!r}; expected .csv or .npy")

    @classmethod
    def from_path(
        cls,
        points: Sequence[Sequence[float]] | np.ndarray,
        speed: float,
        t0: float = 0.0,
        yaw: Sequence[float] | np.ndarray | None = None,
        start_yaw: float | None = None,
        *,
        interpolation: Interpolation = "screw",
    ) -> ReferenceTrajectory:
        """Time-parametrize a polyline ``(K, 2)`` driven at a constant ``speed`` (m/s).

        One sample per vertex at ``t0 + cumulative length / speed``. The yaw of each vertex is the direction
        of the segment leaving it (the last vertex keeps the previous segment's heading), unless ``yaw``
        ``(K,)`` gives one per vertex. ``start_yaw`` overrides only the first vertex's yaw. Zero-length
        segments are dropped (a repeated vertex keeps its first occurrence and that one's yaw).

        With headings that change from one segment to the next the default screw interpolation between
        two vertices is a circular arc through both (not the straight chord); only with a constant yaw
        (e.g. ``yaw=np.full(K, c)``) does it follow the polyline exactly at ``speed``. With
        ``interpolation="linear"`` or ``"heading"`` the trajectory is the polyline at ``speed`` whatever the
        yaws (``"heading"``: facing along each segment, turning instantly at the vertices; see
        :meth:`resampled` to give the turns time).
        """
        mode = _check_mode(interpolation)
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
        return cls._trusted(times, np.column_stack([pts, yaws]), mode)

    # ---------------------------------------------------------------- export
    def to_csv(self, path: str | Path) -> Path:
        """Write ``t,x,y,yaw`` with full (repr) precision, so :meth:`from_csv` reads back the same numbers.

        The interpolation mode is not stored: pass it to :meth:`from_csv` again.
        """
        path = Path(path)
        rows = ["t,x,y,yaw"]
        rows += [",".join(repr(float(v)) for v in (t, *p)) for t, p in zip(self._t, self._poses, strict=True)]
        path.write_text("\n".join(rows) + "\n", encoding="utf-8")
        logger.debug("wrote %d trajectory samples to %s", len(self), path)
        return path

    def shifted(self, dt: float) -> ReferenceTrajectory:
        """A copy with every time shifted by ``dt`` seconds (same poses and interpolation mode)."""
        dt = _finite_scalar(dt, "dt")
        t = self._t + dt
        if np.any(np.diff(t) <= 0.0):
            raise InputError(f"shifting by {dt} s makes consecutive times equal in floating point")
        return self._trusted(t, self._poses, self._mode)

    # ---------------------------------------------------------------- queries
    def sample_many(self, times: Sequence[float] | np.ndarray) -> np.ndarray:
        """Poses ``(M, 3)`` (x, y, yaw) at ``times`` ``(M,)``, clamped to the first / last pose outside the range.

        At ``t <= t0`` the stored first pose, at ``t >= t_end`` the stored last pose, and at an interior sample
        time the start of the segment beginning there (see the module docstring for ``"heading"`` mode).
        """
        tq = _as_float_array(times, "times").reshape(-1)
        if not np.all(np.isfinite(tq)):
            raise InputError(f"times: sample {int(np.argmax(~np.isfinite(tq)))} is not finite")
        out = self._eval(*self._locate(tq))
        # Only "heading" mode needs the first one (its first segment starts at the heading, not the stored yaw).
        out[tq <= self._t[0]] = self._poses[0]
        out[tq >= self._t[-1]] = self._poses[-1]
        return out

    def sample(self, t: float) -> Pose2D:
        """The reference pose at time ``t`` (seconds).

        At a sample time exactly the stored sample in ``"screw"`` and ``"linear"`` modes; in ``"heading"`` mode
        the stored sample at ``t0`` and ``t_end`` and ``(x_i, y_i, heading of the segment starting there)``
        at an interior sample time (the stored yaw if that segment does not move).
        """
        return Pose2D(*self.sample_many([_finite_scalar(t, "t")])[0])

    def velocity(self, t: float) -> np.ndarray:
        """Body-frame twist ``(vx, vy, omega)`` of the segment containing ``t``; zero outside ``[t0, t_end]``.

        At an interior sample time the segment that starts there is used (at ``t_end`` the last one).

        * ``"screw"``: the segment's constant twist ``log(pose_i^-1 pose_{i+1}) / dt_i``.
        * ``"linear"`` / ``"heading"``: ``(vx, vy) = R(yaw(t))^T (p_{i+1} - p_i) / dt_i`` and
          ``omega = dyaw_i / dt_i``, where ``yaw(t)`` is the segment's interpolated yaw at ``t`` (in
          ``"heading"`` mode the heading of a moving segment, so ``(|chord| / dt_i, 0, 0)``, also at ``t0``)
          and ``dyaw_i`` its yaw change (0 on a moving ``"heading"`` segment). The linear body velocity
          turns with the yaw, so it is only constant over a segment that does not turn.
        """
        t = _finite_scalar(t, "t")
        if t < self._t[0] or t > self._t[-1]:
            return np.zeros(3)
        idx, s = self._locate(np.array([t]))
        i = int(idx[0])
        if self._mode == "screw":
            return self._xi[i] / self._dt[i]
        yaw = self._yaw0[i] + s[0] * self._dyaw[i]
        vx, vy = self._d[i] / self._dt[i]
        c, sn = math.cos(yaw), math.sin(yaw)
        return np.array([c * vx + sn * vy, -sn * vx + c * vy, self._dyaw[i] / self._dt[i]])

    def path_points(self, spacing: float = 0.05) -> np.ndarray:
        """Interpolated positions ``(M, 2)`` about ``spacing`` metres apart along the path, first and last included.

        The path is the screw arcs (``"screw"``) or the straight chords (``"linear"``, ``"heading"``). Each
        segment is split evenly into ``ceil(length / spacing)`` pieces, so consecutive points are at most
        ``spacing`` (to rounding) apart along the path; segments that only rotate add no point.
        """
        spacing = _positive(spacing, "spacing", "m")
        times = [self._t[:1]]
        for i, length in enumerate(self._len):
            if length <= 0.0:
                continue
            # The 1e-9 keeps rounding noise in the length from adding a piece (2.0000000001 / 0.1).
            n = max(1, math.ceil(length / spacing - 1e-9))
            times.append(self._t[i] + self._dt[i] * np.arange(1, n + 1) / n)
        if len(times) == 1:  # rotation only: a single position
            return self._poses[:1, :2].copy()
        pts = self.sample_many(np.concatenate(times))[:, :2]
        pts[-1] = self._poses[-1, :2]
        return pts

    # ---------------------------------------------------------------- resampling
    def resampled(
        self,
        spacing: float | None = None,
        speed: float | None = None,
        *,
        yaw_rate: float = 1.0,
        yaw_step: float = 0.1,
    ) -> ReferenceTrajectory:
        """A denser and/or re-timed copy in the same interpolation mode (the sparse-waypoint fix).

        ``speed`` (m/s) re-times the path, as the current mode interpolates it, to be driven at that constant
        speed from ``t0``: a segment whose path has length ``L > 0`` (arc or chord; over 1e-9 m) takes
        ``L / speed``, a turn in place of ``dyaw`` takes ``|dyaw| / yaw_rate`` (rad/s), and a pause (neither
        moving nor turning) is dropped. ``yaw_rate`` does not cap the turning on moving segments: there the
        yaw changes by the segment's ``dyaw`` over ``L / speed``. In ``"heading"`` mode each jump of the
        yaw (at ``t0`` from the stored first yaw to the first heading, at every corner, and at the end to
        the stored last yaw) becomes a turn in place at ``yaw_rate``: a sample is inserted at the corner so
        the reference arrives along the old heading, turns the short way, then drives the next segment.
        In the other modes the samples keep their poses and only their times change; in every mode the
        path is the same.

        ``spacing`` (m) then inserts samples along the current interpolation, keeping the original ones:
        each segment is split evenly into ``max(ceil(L / spacing), ceil(|dyaw| / yaw_step))`` pieces, so
        consecutive samples are at most ``spacing`` apart along the path and turn at most ``yaw_step``
        (rad; turns in place included; the yaw jumps of ``"heading"`` mode stay jumps, ``speed`` removes them).
        Spacing-only resampling leaves :meth:`sample_many` unchanged at every time (to rounding): the
        inserted samples are poses of the trajectory itself.

        At least one of ``spacing`` and ``speed`` must be given; all values must be finite and > 0.
        """
        if spacing is None and speed is None:
            raise InputError("resampled needs spacing (m) and/or speed (m/s); both are None")
        spacing = None if spacing is None else _positive(spacing, "spacing", "m")
        speed = None if speed is None else _positive(speed, "speed", "m/s")
        yaw_rate = _positive(yaw_rate, "yaw_rate", "rad/s")
        yaw_step = _positive(yaw_step, "yaw_step", "rad")
        out = self if speed is None else self._retimed(speed, yaw_rate)
        return out if spacing is None else out._subdivided(spacing, yaw_step)

    def _retimed(self, speed: float, yaw_rate: float) -> ReferenceTrajectory:
        moving = self._len > _STILL
        turning = np.abs(self._dyaw) > _STILL_ANGLE
        kept = moving | turning
        if not np.any(kept):
            raise InputError("the trajectory neither moves nor turns: there is nothing to drive at a speed")
        if self._mode == "heading":
            t, poses = self._retimed_heading(speed, yaw_rate, moving, kept)
        else:
            duration = np.where(moving, self._len / speed, np.abs(self._dyaw) / yaw_rate)[kept]
            t = self._t[0] + np.concatenate([[0.0], np.cumsum(duration)])
            # A pause drops the sample that ends it; a final pause keeps the stored last pose instead.
            poses = self._poses[np.concatenate([[True], kept])].copy()
            poses[-1] = self._poses[-1]
        if np.any(np.diff(t) <= 0.0):
            raise InputError("speed / yaw_rate: a segment is too short for the time to advance at this t0")
        return self._trusted(t, poses, self._mode)

    def _retimed_heading(
        self, speed: float, yaw_rate: float, moving: np.ndarray, kept: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Times and poses of the re-timed "heading" trajectory, with a turn in place at each yaw jump."""
        p = self._poses
        times, poses = [float(self._t[0])], [p[0].copy()]
        yaw = float(p[0, 2])  # the reference's yaw at the last sample written

        def turn_to(target: float) -> None:
            jump = float(_wrap(target - yaw))
            if abs(jump) > _STILL_ANGLE:
                times.append(times[-1] + abs(jump) / yaw_rate)
                poses.append(np.array([poses[-1][0], poses[-1][1], target]))

        for i in np.flatnonzero(kept):
            if moving[i]:
                heading = float(self._yaw0[i])
                turn_to(heading)
                times.append(times[-1] + float(self._len[i]) / speed)
                poses.append(np.array([p[i + 1, 0], p[i + 1, 1], heading]))
                yaw = heading
            else:  # a turn in place between the stored yaws
                turn_to(float(p[i, 2]))
                times.append(times[-1] + abs(float(self._dyaw[i])) / yaw_rate)
                poses.append(p[i + 1].copy())
                yaw = float(p[i + 1, 2])
        turn_to(float(p[-1, 2]))
        poses[-1] = p[-1].copy()  # the stored last pose (equal to rounding, or the end of the final turn)
        return np.array(times), np.array(poses)

    def _subdivided(self, spacing: float, yaw_step: float) -> ReferenceTrajectory:
        # The 1e-9 keeps rounding noise from adding a piece (2.0000000001 / 0.1).
        pieces = np.maximum(np.ceil(self._len / spacing - 1e-9), np.ceil(np.abs(self._dyaw) / yaw_step - 1e-9))
        pieces = np.maximum(pieces, 1.0)
        total = float(np.sum(pieces)) + 1.0
        if total > _MAX_SAMPLES:
            raise InputError(f"spacing {spacing} m / yaw_step {yaw_step} rad would make {total:.3g} samples")
        n = pieces.astype(int)
        seg = np.repeat(np.arange(len(n)), n)
        k = np.arange(seg.shape[0]) - np.repeat(np.cumsum(n) - n, n)
        s = k / n[seg]
        # Inserted samples are poses of this trajectory (segment, fraction), not sample_many(time): a time
        # rounded onto the next sample would pick the next segment; k == 0 rows are the stored samples.
        poses = np.vstack([np.where((k == 0)[:, None], self._poses[seg], self._eval(seg, s)), self._poses[-1:]])
        t = np.concatenate([np.where(k == 0, self._t[seg], self._t[seg] + self._dt[seg] * s), self._t[-1:]])
        if np.any(np.diff(t) <= 0.0):
            raise InputError(f"spacing {spacing} m is too small for the time to advance between samples")
        return self._trusted(t, poses, self._mode)

    # ---------------------------------------------------------------- waypoint checks
    def check_waypoints(self) -> list[str]:
        """Warnings about waypoints that are probably not what the author meant; each is logged and returned.

        * ``"screw"`` mode: segments whose screw arc bulges off the straight chord between the two samples
          by more than 0.2 m and more than 5 % of the chord, i.e. the yaw turns by more than about 0.4 rad
          over the segment (a turn of ``theta`` over a chord ``c`` gives an arc of length
          ``c (theta / 2) / sin(theta / 2)`` at ``c / 2 * tan(|theta| / 4)`` from the chord at most). That is
          the sparse-waypoint trap: corner waypoints with the yaw of each leg make arcs through the rooms.
          The warning names the samples, chord, arc and bulge, and suggests ``interpolation="linear"``.
        * any mode: ``max |yaw| > 2 pi``, which looks like degrees (the yaw must be in radians).

        Repeated findings are collapsed into one message with a count, so there are at most two.
        :meth:`from_csv`, :meth:`from_numpy` and :meth:`load` log these (naming lines / rows) when reading.
        """
        messages = self._waypoint_warnings("", "sample", range(len(self)))
        for message in messages:
            logger.warning("%s", message)
        return messages

    def _log_waypoint_warnings(self, where: str, noun: str, numbers: Sequence[int]) -> None:
        for message in self._waypoint_warnings(where, noun, numbers):
            logger.warning("%s", message)

    def _waypoint_warnings(self, where: str, noun: str, numbers: Sequence[int]) -> list[str]:
        """The :meth:`check_waypoints` messages; sample ``i`` is called ``f"{noun} {numbers[i]}"``."""
        messages = []
        if self._mode == "screw":
            theta = np.abs(self._xi[:, 2])
            chord = np.hypot(self._d[:, 0], self._d[:, 1])
            arc = self._len
            # Circle of radius arc / theta: sagitta arc (1 - cos(theta / 2)) / theta = arc 2 sin^2(theta / 4) / theta.
            safe = np.where(theta < _SMALL_ANGLE, 1.0, theta)
            bulge = np.where(theta < _SMALL_ANGLE, arc * theta / 8.0, arc * 2.0 * np.sin(safe / 4.0) ** 2 / safe)
            flagged = np.flatnonzero((bulge > _BULGE_M) & (bulge > _BULGE_FRACTION * chord))
            if flagged.size:
                worst = np.sort(flagged[np.argsort(-bulge[flagged], kind="stable")[:_WARN_EXAMPLES]])
                details = [
                    f"{noun}s {numbers[i]}-{numbers[i + 1]}: yaw turns {math.degrees(theta[i]):.0f} deg, "
                    f"arc {arc[i]:.3g} m for a chord of {chord[i]:.3g} m, up to {bulge[i]:.3g} m off it"
                    for i in worst
                ]
                more = f"; and {flagged.size - worst.size} more" if flagged.size > worst.size else ""
                what = "a segment" if flagged.size == 1 else f"{flagged.size} segments (the largest listed)"
                messages.append(
                    f"{where}screw interpolation (constant body twist) makes {what} a curve far from the straight "
                    f"line between the waypoints: {'; '.join(details)}{more}. For straight legs between sparse "
                    f'waypoints use interpolation="linear" or "heading" (CLI --interpolate linear), '
                    f"or give the samples densely"
                )
        yaw = np.abs(self._poses[:, 2])
        i = int(np.argmax(yaw))
        if yaw[i] > 2.0 * math.pi + 1e-6:
            messages.append(
                f"{where}yaw must be in radians; values up to {yaw[i]:.4g} ({noun} {numbers[i]}) look like "
                f"degrees (ignore this if the yaw is unwrapped over several turns)"
            )
        return messages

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
    def interpolation(self) -> str:
        """The interpolation mode between samples: ``"screw"``, ``"linear"`` or ``"heading"``."""
        return self._mode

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
        """Path length in metres: the sum of the screw arc lengths (``|v| dt`` per segment) or of the chords."""
        return float(np.sum(self._len))

    @property
    def max_speed(self) -> float:
        """Largest translational speed ``|v_xy|`` (m/s) over the segments (arc or chord length / dt)."""
        return float(np.max(self._len / self._dt))

    def __len__(self) -> int:
        return int(self._t.shape[0])

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ReferenceTrajectory):
            return NotImplemented
        return (
            self._mode == other._mode
            and np.array_equal(self._t, other._t)
            and np.array_equal(self._poses, other._poses)
        )

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return (
            f"ReferenceTrajectory({len(self)} samples, t = {self.t0:g}..{self.t_end:g} s, "
            f"length {self.length:.3g} m, max speed {self.max_speed:.3g} m/s, interpolation {self._mode!r})"
        )
