"""A 3D lidar (``n_elevation`` rings of ``n_azimuth`` beams) for the free-flying body.

Beams are fixed in the body frame: ring ``i`` at elevation ``e_i`` (evenly spaced from
``elevation[0]`` to ``elevation[1]``, low to high), beam ``j`` of a ring at azimuth
``-pi + 2 pi j / n_azimuth``; beam ``i * n_azimuth + j`` points along
``(cos e cos a, cos e sin a, sin e)`` from the mount point. Ranges are noise-free casts plus
Gaussian noise on the returns, then the faults of :class:`envs.faults.Faults`, exactly as the
planar lidar: :meth:`envs.lidar.BeamPattern.finish` (noise) and
:func:`envs.fault_injection.corrupt_scan` (faults) run on the flat beam arrays.

Two ways to cast, the same result up to Bullet's 1 mm ray tolerance (:mod:`envs.scene3d`):

* ``backend="analytic"`` (default): exact ray-sphere, ray-finite-cylinder and ray-box
  intersections against the scene's :class:`~envs.world_map3d.WorldMap3D` in numpy. Only the
  beams that can meet an obstacle are tested: every sphere, and every piece of a trunk cut into
  segments about ``2 r`` long, is bounded by a sphere whose angular cap (half-angle
  ``asin(rho / L)`` at distance ``L``) is mapped to the rings within that angle and to the
  azimuths within ``asin(sin(beta) / cos(elevation))`` (the meridians tangent to the cap; all
  azimuths when the cap holds a pole). About 1.3 ms (at most 2 ms) per 16 x 360 scan in the
  default forest (measured on a shared 2-core machine); it sees only what the world map holds;
* ``backend="bullet"``: :meth:`envs.scene3d.BulletScene3D.cast_rays` (``p.rayTestBatch``); sees
  whatever the PyBullet scene holds, within Bullet's 1 mm ray tolerance; 16-68 ms per 16 x 360
  scan in the default forest (median 28 ms single-threaded): Bullet casts rays against
  cylinders by an iterative convex cast, slow next to many tall trunks, and an empty scene
  already costs ~3 ms of call overhead.

The robot never returns a beam (Bullet's collision filter; the analytic cast does not know it).
A beam that starts inside an obstacle returns range 0 (analytic).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from sos_safety import ConfigError, InputError, Pose3D

from .fault_injection import corrupt_scan
from .faults import Faults
from .lidar import BeamPattern
from .options import check_real
from .scene3d import BulletScene3D
from .world_map3d import WorldMap3D

#: Backends of :class:`Lidar3D`.
BACKENDS = ("analytic", "bullet")
#: Angular slack of the analytic cast's culling, radians (covers rounding in the cap bounds).
_CULL_SLACK = 1e-7


@dataclass(frozen=True, eq=False)
class Scan3D:
    """One 3D scan (body frame).

    Attributes:
        ranges: ``(N,)`` measured range per beam from the mount, m; ``max_range`` where nothing returned.
        hit: ``(N,)`` bool, the beam returned.
        directions: ``(N, 3)`` unit beam directions (body frame), in beam order.
        points_body: ``(K, 3)`` returned points (beams with ``hit``), body frame: mount + range * direction.
        point_spacing: ``(K,)`` arc spacing at each point's range, ``range * beam_spacing``, m:
            no surface between neighbouring beams hides farther than this from a returned point
            laterally (the free region's bulge allowance).
        beam_spacing: the largest angle between neighbouring beams, radians.
        timing: seconds spent: ``cast_s`` (the noise-free cast) and ``total_s``.
    """

    ranges: np.ndarray
    hit: np.ndarray
    directions: np.ndarray
    points_body: np.ndarray
    point_spacing: np.ndarray
    beam_spacing: float
    timing: dict = field(default_factory=dict)

    @property
    def hit_ranges(self) -> np.ndarray:
        """Ranges of the returned beams, ``(K,)``."""
        return self.ranges[self.hit]


def _int(name: str, value: object, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise ConfigError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


# ----------------------------------------------------------------------------------------------
# The analytic cast
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class _Bounds:
    """Bounding spheres of a world's obstacles: ``centres (B, 3)``, ``radii (B,)`` and, per
    sphere, the obstacle it bounds (``kind`` 0: cylinder, 1: sphere; ``index`` in its array)."""

    centres: np.ndarray
    radii: np.ndarray
    kind: np.ndarray
    index: np.ndarray


def _bounding_spheres(world: WorldMap3D) -> _Bounds:
    cyl, sph = world.cylinders, world.spheres
    centres, radii, kind, index = [sph[:, :3]], [sph[:, 3]], [np.ones(len(sph), int)], [np.arange(len(sph))]
    if len(cyl):
        r, z0, z1 = cyl[:, 2], cyl[:, 3], cyl[:, 4]
        n_seg = np.maximum(1, np.ceil((z1 - z0) / (2.0 * r))).astype(int)
        k = np.repeat(np.arange(len(cyl)), n_seg)
        local = np.arange(len(k)) - np.repeat(np.cumsum(n_seg) - n_seg, n_seg)
        h = ((z1 - z0) / n_seg)[k]
        zc = z0[k] + (local + 0.5) * h
        centres.append(np.column_stack([cyl[k, 0], cyl[k, 1], zc]))
        radii.append(np.hypot(r[k], 0.5 * h) * (1.0 + 1e-9))
        kind.append(np.zeros(len(k), int))
        index.append(k)
    return _Bounds(np.concatenate(centres), np.concatenate(radii), np.concatenate(kind), np.concatenate(index))


def ray_sphere_entry(o: np.ndarray, w: np.ndarray, spheres: np.ndarray) -> np.ndarray:
    """Entry distance of rays into spheres, pairwise.

    Args:
        o: ``(3,)`` common ray origin.
        w: ``(P, 3)`` unit directions.
        spheres: ``(P, 4)`` rows ``(x, y, z, r)``.

    Returns:
        ``(P,)`` the smallest ``t >= 0`` with ``o + t w`` in the closed ball (0 from inside,
        ``inf`` without one); ``q / (-b + sqrt(b^2 - q))``, free of cancellation.
    """
    m = o - spheres[:, :3]
    b = np.einsum("ij,ij->i", m, w)
    q = np.einsum("ij,ij->i", m, m) - spheres[:, 3] ** 2
    disc = b * b - q
    with np.errstate(invalid="ignore", divide="ignore"):
        t = q / (np.sqrt(disc) - b)
    return np.where(q <= 0.0, 0.0, np.where((disc >= 0.0) & (b < 0.0), t, np.inf))


def ray_cylinder_entry(o: np.ndarray, w: np.ndarray, cylinders: np.ndarray) -> np.ndarray:
    """Entry distance of rays into vertical finite cylinders, pairwise.

    The solid cylinder is the infinite one ``(x - cx)^2 + (y - cy)^2 <= r^2`` cut by the slab
    ``z_min <= z <= z_max``: the ray's parameter interval in it is the intersection of the two
    intervals, and the entry is its start (clipped to 0).

    Args:
        o: ``(3,)`` common ray origin.
        w: ``(P, 3)`` unit directions.
        cylinders: ``(P, 5)`` rows ``(x, y, r, z_min, z_max)``.

    Returns:
        ``(P,)`` entry distances (0 from inside, ``inf`` without a hit).
    """
    mx, my = o[0] - cylinders[:, 0], o[1] - cylinders[:, 1]
    a = w[:, 0] ** 2 + w[:, 1] ** 2
    b = mx * w[:, 0] + my * w[:, 1]
    q = mx * mx + my * my - cylinders[:, 2] ** 2
    disc = b * b - a * q
    vertical = a <= 1e-24
    with np.errstate(invalid="ignore", divide="ignore"):
        root = np.sqrt(np.maximum(disc, 0.0))
        # roots t_in <= t_out of a t^2 + 2 b t + q = 0; t_in = q / (-b + root) avoids cancellation
        t_in = np.where(q <= 0.0, -np.inf, q / (root - b))
        t_out = (root - b) / a
        xy_ok = np.where(vertical, q <= 0.0, (disc >= 0.0) & ((q <= 0.0) | (b < 0.0)))
        t_in = np.where(vertical, -np.inf, t_in)
        t_out = np.where(vertical, np.inf, t_out)
        wz = w[:, 2]
        flat = np.abs(wz) <= 1e-300
        tz0 = (cylinders[:, 3] - o[2]) / wz
        tz1 = (cylinders[:, 4] - o[2]) / wz
        inside_z = (cylinders[:, 3] <= o[2]) & (o[2] <= cylinders[:, 4])
        z_lo = np.where(flat, np.where(inside_z, -np.inf, np.inf), np.minimum(tz0, tz1))
        z_hi = np.where(flat, np.where(inside_z, np.inf, -np.inf), np.maximum(tz0, tz1))
    entry = np.maximum(t_in, z_lo)
    exit_ = np.minimum(t_out, z_hi)
    ok = xy_ok & (entry <= exit_) & (exit_ >= 0.0)
    return np.where(ok, np.maximum(entry, 0.0), np.inf)


def ray_box_exit(o: np.ndarray, w: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    """Where rays from ``o`` inside the box ``bounds`` ``(2, 3)`` leave it (the first boundary
    face met), ``(P,)``; 0 for an origin outside."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(w > 0.0, (bounds[1] - o) / w, np.where(w < 0.0, (bounds[0] - o) / w, np.inf))
    inside = bool(np.all(o >= bounds[0]) and np.all(o <= bounds[1]))
    return np.maximum(t.min(axis=1), 0.0) if inside else np.zeros(len(w))


class _GridCaster:
    """The culled closed-form cast of one beam grid (see the module docs)."""

    def __init__(self, elevations: np.ndarray, n_azimuth: int, directions: np.ndarray):
        self.el = elevations
        self.n_az = n_azimuth
        self.d_az = 2.0 * math.pi / n_azimuth
        self.dirs = directions
        self._world: WorldMap3D | None = None
        self._bounds: _Bounds | None = None

    def _bounds_of(self, world: WorldMap3D) -> _Bounds:
        if self._world is not world:
            self._world, self._bounds = world, _bounding_spheres(world)
        return self._bounds

    def candidates(self, world: WorldMap3D, o: np.ndarray, R: np.ndarray, max_range: float):
        """``(beam, obstacle kind, obstacle index)`` arrays of every pair whose bounding cap
        holds the beam."""
        bs = self._bounds_of(world)
        v = (bs.centres - o) @ R  # body-frame offsets of the bounding spheres
        L = np.linalg.norm(v, axis=1)
        rho = bs.radii
        near = L - rho <= max_range
        v, L, rho, kind, index = v[near], L[near], rho[near], bs.kind[near], bs.index[near]
        n_az = self.n_az
        inside = L <= rho  # the origin is in the bounding sphere: every beam is a candidate
        safe = np.where(inside, 1.0, L)
        beta = np.where(inside, math.pi, np.arcsin(np.minimum(rho / safe, 1.0))) + _CULL_SLACK
        eps = np.where(inside, 0.0, np.arcsin(np.clip(v[:, 2] / safe, -1.0, 1.0)))
        alpha = np.arctan2(v[:, 1], v[:, 0])
        r0 = np.searchsorted(self.el, eps - beta, side="left")
        r1 = np.searchsorted(self.el, eps + beta, side="right")
        pole = inside | (np.abs(eps) + beta >= 0.5 * math.pi)
        with np.errstate(invalid="ignore"):
            half = np.where(pole, math.pi, np.arcsin(np.minimum(np.sin(beta) / np.cos(eps), 1.0)) + _CULL_SLACK)
        j0 = np.ceil((alpha - half + math.pi) / self.d_az - 1e-9).astype(np.int64)
        j1 = np.floor((alpha + half + math.pi) / self.d_az + 1e-9).astype(np.int64)
        m = np.minimum(j1 - j0 + 1, n_az)
        j0 = np.where(m >= n_az, 0, j0)
        rows = np.maximum(r1 - r0, 0)
        count = rows * np.maximum(m, 0)
        total = int(count.sum())
        if total == 0:
            return np.zeros(0, np.int64), kind[:0], index[:0]
        owner = np.repeat(np.arange(len(count)), count)
        local = np.arange(total) - np.repeat(np.cumsum(count) - count, count)
        mm = m[owner]
        row = r0[owner] + local // mm
        col = (j0[owner] + local % mm) % n_az
        beam = row * n_az + col
        return beam, kind[owner], index[owner]

    def cast(self, world: WorldMap3D, o: np.ndarray, R: np.ndarray, max_range: float) -> np.ndarray:
        """Exact first-return distance of every beam from ``o`` (finite: from inside the bounds
        every beam meets the boundary), ``(N,)``."""
        W = self.dirs @ R.T  # world-frame beam directions
        t = ray_box_exit(o, W, world.bounds)
        beam, kind, index = self.candidates(world, o, R, max_range)
        if len(beam):
            dist = np.empty(len(beam))
            c = kind == 0
            if np.any(c):
                dist[c] = ray_cylinder_entry(o, W[beam[c]], world.cylinders[index[c]])
            s = ~c
            if np.any(s):
                dist[s] = ray_sphere_entry(o, W[beam[s]], world.spheres[index[s]])
            np.minimum.at(t, beam, dist)
        return t


# ----------------------------------------------------------------------------------------------
# The lidar
# ----------------------------------------------------------------------------------------------
class Lidar3D(BeamPattern):
    """A 3D lidar fixed to the body (see the module docs for the beam order and the backends).

    Attributes:
        n_elevation, n_azimuth: the grid; ``n_beams = n_elevation * n_azimuth``.
        elevations: ``(n_elevation,)`` ring elevations, radians, ascending.
        azimuths: ``(n_azimuth,)`` beam azimuths, radians, from ``-pi``.
        directions: ``(n_beams, 3)`` unit beam directions, body frame.
        beam_spacing: the largest angle between a beam and its neighbour in its ring or in the
            next ring, radians.
        max_range: m. noise_std: Gaussian range noise, m. mount: ``(3,)`` body-frame origin.
        backend: ``"analytic"`` or ``"bullet"``.
    """

    def __init__(
        self,
        n_elevation: int = 16,
        n_azimuth: int = 360,
        elevation: Sequence[float] = (-15.0, 15.0),
        max_range: float = 8.0,
        noise: float = 0.01,
        mount: Sequence[float] = (0.0, 0.0, 0.0),
        *,
        backend: str = "analytic",
        threads: int = 1,
    ):
        """Build the beam grid.

        Args:
            n_elevation: rings, at least 1 (one ring sits at the middle of ``elevation``).
            n_azimuth: beams per ring, at least 3.
            elevation: (lowest, highest) ring elevation, degrees, within [-90, 90].
            max_range: range, m (> 0); a beam without a return reads ``max_range``.
            noise: standard deviation of Gaussian noise on returned ranges, m (>= 0).
            mount: the lidar's origin in the body frame, m.
            backend: ``"analytic"`` (exact, fast, against the world map) or ``"bullet"``
                (``p.rayTestBatch`` in the PyBullet scene).
            threads: ``numThreads`` for the Bullet backend (1: this thread, 0: all cores).

        Raises:
            ConfigError: an invalid argument.
        """
        n_el = _int("n_elevation", n_elevation, 1)
        n_az = _int("n_azimuth", n_azimuth, 3)
        try:
            lo, hi = (check_real("elevation", v) for v in elevation)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"elevation must be (lowest, highest) in degrees, got {elevation!r}") from exc
        if not (-90.0 <= lo <= hi <= 90.0):
            raise ConfigError(
                f"elevation must be (lowest, highest) with -90 <= lowest <= highest <= 90, got {elevation!r}"
            )
        if n_el > 1 and lo == hi:
            raise ConfigError(f"{n_el} rings need lowest < highest elevation, got {elevation!r}")
        rng_max = check_real("max_range", max_range)
        if rng_max <= 0.0:
            raise ConfigError(f"max_range must be > 0, got {max_range!r}")
        std = check_real("noise", noise)
        if std < 0.0:
            raise ConfigError(f"noise must be >= 0, got {noise!r}")
        try:
            mnt = np.array([check_real("mount", v) for v in mount], dtype=float)
        except TypeError as exc:
            raise ConfigError(f"mount must be (x, y, z) in the body frame, got {mount!r}") from exc
        if mnt.shape != (3,):
            raise ConfigError(f"mount must be (x, y, z) in the body frame, got {mount!r}")
        if backend not in BACKENDS:
            raise ConfigError(f"backend must be one of {BACKENDS}, got {backend!r}")
        n_threads = _int("threads", threads, 0)
        super().__init__(n_beams=n_el * n_az, max_range=rng_max, height=float(mnt[2]), noise_std=std)
        self.n_elevation, self.n_azimuth = n_el, n_az
        self.elevation_deg = (lo, hi)
        self.elevations = (
            np.radians(np.linspace(lo, hi, n_el)) if n_el > 1 else np.array([math.radians(0.5 * (lo + hi))])
        )
        self.azimuths = np.arange(n_az) * (2.0 * math.pi / n_az) - math.pi
        E, A = np.meshgrid(self.elevations, self.azimuths, indexing="ij")
        self.directions = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1).reshape(-1, 3)
        self.directions.setflags(write=False)
        # BeamPattern.finish and corrupt_scan read these: flat per-beam arrays
        self.angles = A.reshape(-1)
        self._dirs = self.directions
        d_el = float(np.diff(self.elevations).max()) if n_el > 1 else 0.0
        widest = float(np.cos(np.abs(self.elevations).min()))
        d_az = 2.0 * math.asin(min(1.0, widest * math.sin(math.pi / n_az)))
        self.beam_spacing = max(d_el, d_az)
        self.noise = std
        self.mount = mnt
        self.mount.setflags(write=False)
        self.backend = backend
        self.threads = n_threads
        self._grid = _GridCaster(self.elevations, n_az, self.directions)

    # ------------------------------------------------------------------------------------------
    def cast(self, scene: BulletScene3D | WorldMap3D, pose: Pose3D) -> tuple[np.ndarray, np.ndarray]:
        """The noise-free scan: ``(ranges (N,), hit (N,))``, ``max_range`` where nothing returns.

        Args:
            scene: the PyBullet scene (either backend) or a world map (analytic backend only).
            pose: the body's pose (world frame).

        Returns:
            Ranges from the mount and the returns.

        Raises:
            InputError: a world map given to the Bullet backend, or a bad pose or scene.
        """
        pose = Pose3D.coerce(pose)
        o = pose.transform(self.mount[None])[0]
        R = pose.rotation
        if self.backend == "bullet":
            if not isinstance(scene, BulletScene3D):
                raise InputError("the bullet lidar backend needs a BulletScene3D (a WorldMap3D has no PyBullet client)")
            W = self.directions @ R.T
            frac, hit = scene.cast_rays(np.broadcast_to(o, W.shape), o + self.max_range * W, threads=self.threads)
            return np.where(hit, frac * self.max_range, self.max_range), hit
        world = scene.world if isinstance(scene, BulletScene3D) else scene
        if not isinstance(world, WorldMap3D):
            raise InputError(f"scene must be a BulletScene3D (built) or a WorldMap3D, got {type(scene).__name__}")
        t = self._grid.cast(world, o, R, self.max_range)
        hit = t <= self.max_range
        return np.where(hit, t, self.max_range), hit

    def scan(
        self,
        scene: BulletScene3D | WorldMap3D,
        pose: Pose3D,
        rng: np.random.Generator | None = None,
        faults: Faults | None = None,
        *,
        min_range: float | None = None,
    ) -> Scan3D:
        """One scan from ``pose``: the cast, range noise (from ``rng``), then ``faults``.

        Args:
            scene: see :meth:`cast`.
            pose: the body's pose (world frame).
            rng: the generator every random draw comes from (noise and faults); ``None``: no
                noise (and no faults allowed).
            faults: sensor faults (``beam_dropout``, ``scan_blackout``, ``spurious_returns``,
                ``range_noise``, ``range_bias``), applied as :func:`envs.fault_injection.corrupt_scan`.
            min_range: the shortest ghost range of ``spurious_returns`` (default: the scene
                robot's radius plus the mount's distance from the body origin, 0 for a map).

        Returns:
            The scan.

        Raises:
            InputError: faults without a generator, or bad inputs (see :meth:`cast`).
        """
        t0 = time.perf_counter()
        ranges, hit = self.cast(scene, pose)
        t1 = time.perf_counter()
        scan = self.finish(ranges, hit, rng)
        f = Faults.coerce(faults)
        if f.beam_dropout or f.scan_blackout or f.spurious_returns or f.range_noise or f.range_bias:
            if rng is None:
                raise InputError("lidar faults draw from a random generator: pass rng")
            if min_range is None:
                robot = scene.robot if isinstance(scene, BulletScene3D) else None
                min_range = (robot.radius + float(np.linalg.norm(self.mount))) if robot is not None else 0.0
            scan = corrupt_scan(scan, f, rng, self.max_range, float(min_range))
        r, h = scan.ranges, scan.hit
        pts = self.mount + self.directions[h] * r[h, None]
        return Scan3D(
            ranges=r,
            hit=h,
            directions=self.directions,
            points_body=pts,
            point_spacing=r[h] * self.beam_spacing,
            beam_spacing=self.beam_spacing,
            timing={"cast_s": t1 - t0, "total_s": time.perf_counter() - t0},
        )
