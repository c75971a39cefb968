"""Independent closed-form truths for the 3D scene and lidar tests.

Written differently from the library on purpose: a ray meets a finite vertical cylinder at the
nearest of its side root (checked against the height range) and its two cap crossings (checked
against the disk); a sphere by the textbook quadratic root; the box bounds face by face (each
crossing checked against the face's rectangle). ``grow`` dilates every obstacle (radius, height
range) and shrinks the bounds by the same amount (negative: the other way round), so that a cast
with a tolerance ``delta`` can be bracketed between the worlds grown and shrunk by ``delta``.
"""

from __future__ import annotations

import numpy as np

from envs.world_map3d import WorldMap3D


def sphere_entry(O: np.ndarray, D: np.ndarray, c: np.ndarray, r: float) -> np.ndarray:
    """``(N,)`` first ``t >= 0`` of rays ``O + t D`` (unit ``D``) in the ball; 0 inside; inf."""
    m = O - c
    b = (m * D).sum(axis=1)
    cc = (m * m).sum(axis=1) - r * r
    disc = b * b - cc
    with np.errstate(invalid="ignore"):
        t = -b - np.sqrt(disc)
    out = np.where((disc >= 0) & (t >= 0), t, np.inf)
    return np.where(cc <= 0, 0.0, out)


def cylinder_entry(O: np.ndarray, D: np.ndarray, cyl: np.ndarray) -> np.ndarray:
    """``(N,)`` entry into the solid vertical cylinder ``(x, y, r, z0, z1)``: side or caps."""
    x, y, r, z0, z1 = cyl
    mx, my = O[:, 0] - x, O[:, 1] - y
    inside = (mx * mx + my * my <= r * r) & (O[:, 2] >= z0) & (O[:, 2] <= z1)
    a = D[:, 0] ** 2 + D[:, 1] ** 2
    b = mx * D[:, 0] + my * D[:, 1]
    c = mx * mx + my * my - r * r
    disc = b * b - a * c
    best = np.full(len(O), np.inf)
    with np.errstate(invalid="ignore", divide="ignore"):
        t_side = (-b - np.sqrt(disc)) / a
        z_side = O[:, 2] + t_side * D[:, 2]
        side = (a > 0) & (disc >= 0) & (t_side >= 0) & (z_side >= z0) & (z_side <= z1)
        best = np.where(side, np.minimum(best, t_side), best)
        for zc in (z0, z1):
            t_cap = (zc - O[:, 2]) / D[:, 2]
            px, py = O[:, 0] + t_cap * D[:, 0] - x, O[:, 1] + t_cap * D[:, 1] - y
            cap = (D[:, 2] != 0) & (t_cap >= 0) & (px * px + py * py <= r * r)
            best = np.where(cap, np.minimum(best, t_cap), best)
    return np.where(inside, 0.0, best)


def bounds_exit(O: np.ndarray, D: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    """``(N,)`` where rays from inside the box leave it: the nearest face crossing inside its face."""
    best = np.full(len(O), np.inf)
    for axis in range(3):
        others = [k for k in range(3) if k != axis]
        for face in bounds[:, axis]:
            with np.errstate(invalid="ignore", divide="ignore"):
                t = (face - O[:, axis]) / D[:, axis]
            P = O + t[:, None] * D
            on = np.ones(len(O), bool)
            for k in others:
                on &= (P[:, k] >= bounds[0, k] - 1e-12) & (P[:, k] <= bounds[1, k] + 1e-12)
            ok = (D[:, axis] != 0) & (t >= 0) & on
            best = np.where(ok, np.minimum(best, t), best)
    return best


def first_hit(
    O: np.ndarray, D: np.ndarray, world: WorldMap3D, grow: float = 0.0, *, bounds: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """``(t, what)``: the first return of each ray in ``world`` grown by ``grow`` (without the
    boundary if not ``bounds``); ``what`` is ``-1`` for the boundary, ``k`` for cylinder ``k``,
    ``n + j`` for sphere ``j``."""
    lo, hi = world.bounds[0] + grow, world.bounds[1] - grow
    t = bounds_exit(O, D, np.stack([lo, hi])) if bounds else np.full(len(O), np.inf)
    what = np.full(len(O), -1)
    for k, (x, y, r, z0, z1) in enumerate(world.cylinders):
        tk = cylinder_entry(O, D, np.array([x, y, r + grow, z0 - grow, z1 + grow]))
        what = np.where(tk < t, k, what)
        t = np.minimum(t, tk)
    n = len(world.cylinders)
    for j, (x, y, z, r) in enumerate(world.spheres):
        tj = sphere_entry(O, D, np.array([x, y, z]), r + grow)
        what = np.where(tj < t, n + j, what)
        t = np.minimum(t, tj)
    return t, what


def grazing_rays(
    rng: np.random.Generator, world: WorldMap3D, n: int, offsets: tuple[float, float] = (1e-7, 4e-3)
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` rays that pass tangentially at a distance ``+-|offset|`` (log-uniform in ``offsets``)
    from a random surface point of a random obstacle (sphere, cylinder side, or cylinder rim),
    starting 0.5-3 m before it in free space: ``(origins, directions, obstacle)`` with the
    obstacle numbered as in :func:`first_hit`."""
    O, D, K = [], [], []
    n_cyl, n_sph = len(world.cylinders), len(world.spheres)
    while len(O) < n:
        k = int(rng.integers(n_cyl + n_sph))
        u = rng.normal(size=3)
        if k < n_cyl:
            x, y, r, z0, z1 = world.cylinders[k]
            phi = rng.uniform(-np.pi, np.pi)
            radial = np.array([np.cos(phi), np.sin(phi), 0.0])
            if rng.random() < 0.5:  # the side, tangent horizontally or obliquely
                p = np.array([x, y, rng.uniform(z0, z1)]) + r * radial
                normal = radial
            else:  # a rim: the normal between the radial and the vertical
                zc, up = (z1, 1.0) if rng.random() < 0.5 else (z0, -1.0)
                p = np.array([x, y, zc]) + r * radial
                w = rng.uniform(0.1, 0.9)
                normal = np.array([np.cos(phi) * w, np.sin(phi) * w, up * (1 - w)])
                normal /= np.linalg.norm(normal)
        else:
            x, y, z, r = world.spheres[k - n_cyl]
            normal = u / np.linalg.norm(u)
            p = np.array([x, y, z]) + r * normal
        tangent = np.cross(normal, rng.normal(size=3))
        tangent /= np.linalg.norm(tangent)
        off = np.exp(rng.uniform(np.log(offsets[0]), np.log(offsets[1]))) * (1 if rng.random() < 0.5 else -1)
        o = p + off * normal - rng.uniform(0.5, 3.0) * tangent
        if world.point_clearance(o[None])[0] > 0.02:
            O.append(o)
            D.append(tangent)
            K.append(k)
    return np.array(O), np.array(D), np.array(K)


def signed_distance(P: np.ndarray, world: WorldMap3D) -> np.ndarray:
    """``(N,)`` exact signed distance from points to the solid part of ``world`` (obstacles and
    everything outside the bounds): positive in free space, minus the distance to free space
    inside an obstacle (for a cylinder ``max(d_xy, d_z)`` there, the nearer of its side and caps)."""
    lo, hi = world.bounds
    best = np.minimum(P - lo, hi - P).min(axis=1)
    for x, y, r, z0, z1 in world.cylinders:
        d_xy = np.hypot(P[:, 0] - x, P[:, 1] - y) - r
        d_z = np.maximum(z0 - P[:, 2], P[:, 2] - z1)
        out = np.hypot(np.maximum(d_xy, 0.0), np.maximum(d_z, 0.0))
        best = np.minimum(best, np.where((d_xy > 0) | (d_z > 0), out, np.maximum(d_xy, d_z)))
    for x, y, z, r in world.spheres:
        best = np.minimum(best, np.linalg.norm(P - [x, y, z], axis=1) - r)
    return best
