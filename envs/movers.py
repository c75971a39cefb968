"""Moving obstacles: person-size disks that walk through a static world.

Motion model
------------
Each mover is a disk of radius ``radius`` that walks towards a goal drawn from free space and
draws a new goal when it is within :data:`GOAL_REACHED` of it, when its time for that goal runs
out, or when it has not got :data:`STUCK_DISTANCE` away from where it was :data:`STUCK_TIME`
seconds ago (stuck behind an obstacle). Its state is a position, a heading and a speed. Time is
cut into knots ``t_k = k dt`` (``dt = 0.01 s`` by default); every :data:`STEER_KNOTS` knots
(0.1 s) a social-force-like law picks a desired heading:

* the desired direction ``e`` starts as the unit vector to the goal. Each static obstacle (and
  each edge of the bounds) has a band about a turning radius wide outside the knot margin, with
  a weight ``w`` rising from 0 at its outer edge to 1 at the margin. In the band of the nearest
  one (unit normal ``n`` pointing away from it) the component of ``e`` into it is traded for a
  tangential one, ``e <- e + w |e.n|_- (n + side * n_perp)``, so that a mover heading straight
  at an obstacle turns to walk round it (``side``: the goal's side, kept while it is head-on);
  in the inner part of their bands all obstacles push it off, ``e <- e + sum 2 (w - 0.6)_+ n``,
  which adds up to a way out of a wedge between two of them;

and over the following knots the heading turns towards it at most :data:`TURN_RATE` rad/s
while the speed moves towards ``preferred * (0.25 + 0.75 max(cos(heading error), 0))`` with
bounded acceleration (``max_speed / ACCEL_TIME`` per second, twice that when slowing down);
each mover's preferred speed is drawn in ``[0.6, 1.0] * max_speed``.

Movers ignore the robot and each other (they may overlap; a person may walk into a stopped
robot). From the first knot whose position would break the static margin below, a mover
repeats that step with its component into the obstacle removed (it slides along it) as long
as that keeps the margin, and then stands still on its last good knot until the next steering
update turns it away: the heading law keeps this rare (about twenty times in 300 s for 20
movers in the default plaza), the check makes the margin exact. The law is reactive: in a
cluttered map (the default forest, whose 0.4 m gaps a 0.6 m person cannot pass) movers still
run into dead ends and spend about a fifth of the time below 0.2 m/s until they pick new goals.

Positions are computed lazily, :data:`STEER_KNOTS` knots at a time, by a private generator
seeded once from the ``rng`` given at construction, so a mover's path depends only on that
``rng`` and not on the times at which it is queried. Between knots positions are interpolated
linearly and the velocity is the segment's (constant on ``[t_k, t_{k+1})``). All knots are kept
(16 bytes per mover and knot for positions and as many for velocities: 19 MB for 20 movers over
300 s), so queries may go back in time.

Guarantees (exact up to floating-point rounding, ~1e-12 m)
-----------------------------------------------------------
Let ``D(q)`` be the smaller of the signed distance from ``q`` to the nearest obstacle of the
map (circles and boxes: their exact signed distance functions) and the distance from ``q`` to
the edge of ``bounds`` (negative outside). ``D`` is a minimum of 1-Lipschitz functions, hence
1-Lipschitz. With ``R = radius + clearance`` and ``delta = max_speed dt / 2``:

1. *Speed.* Every step is at most ``max_speed dt`` long (``(1 - 1e-12)`` of it, so that rounding
   cannot exceed it), so ``|v| <= max_speed`` at every ``t``.
2. *Continuity.* Positions are piecewise linear, hence continuous, in ``t``.
3. *Static clearance at all times.* Every knot has ``D(p_k) >= R + delta``: the start by
   placement; a later knot either because the knot at the last steering update had
   ``D >= R + delta + STEER_KNOTS * max_speed dt`` (then no knot up to the next update can be
   below ``R + delta``, ``D`` being 1-Lipschitz), or because it was evaluated and kept only if
   it had ``D >= R + delta`` (else the mover stays on a previous knot). A point ``q`` of the
   segment ``p_k p_{k+1}`` (length ``l <= 2 delta``) at distance ``s`` from ``p_k`` has
   ``D(q) >= max(D(p_k) - s, D(p_{k+1}) - (l - s)) >= R + delta - l / 2 >= R``. So each
   mover's disk keeps at least ``clearance`` from every static obstacle and stays inside
   ``bounds`` at every instant, not only at sample times.

``keep_out`` disks ``(x, y, r)`` only constrain the start: at ``t = 0`` no mover's disk
overlaps one (``|p - c| >= r + radius``).

:class:`MoverBodies` puts the movers into a PyBullet client as static vertical capsules (so
the lidar's ``rayTestBatch`` sees them) and :func:`polygon_circle_distance` is the exact signed
distance from a convex footprint to each mover disk, to judge robot-mover contact.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence

import numpy as np
import pybullet as p

from sos_safety import ConfigError, InputError

from .options import check_number
from .world_map import WorldMap

logger = logging.getLogger(__name__)

__all__ = ["MoverBodies", "Movers", "polygon_circle_distance"]

#: Time between knots, seconds.
DT = 0.01
#: Largest heading rate, rad/s.
TURN_RATE = 2.0
#: Seconds from rest to ``max_speed`` (the acceleration bound is ``max_speed / ACCEL_TIME``).
ACCEL_TIME = 1.0
#: A goal closer than this (m) counts as reached.
GOAL_REACHED = 0.5
#: Goals are this much (m) farther from obstacles than the knot margin.
GOAL_MARGIN = 0.2
#: A new goal is preferably at least this far (m) from the mover.
MIN_GOAL_DISTANCE = 2.0
#: Knots between two evaluations of the heading law (0.1 s at the default ``dt``).
STEER_KNOTS = 10
#: A mover that has not got this far (m) from where it was ``STUCK_TIME`` seconds ago ...
STUCK_DISTANCE = 1.0
#: ... is stuck and draws a new goal.
STUCK_TIME = 4.0
#: Placement attempts per mover.
PLACEMENT_ATTEMPTS = 100
#: Candidate goal points drawn at construction.
GOAL_POOL = 2048
#: Height of a mover's body in PyBullet, m.
MOVER_HEIGHT = 2.0

#: Maps with more obstacles than this get per-cell obstacle lists (:class:`_StaticDistance`).
DENSE_OBSTACLES = 24
#: Their cell size, m.
CELL_SIZE = 1.0

_SPEED_SAFETY = 1.0 - 1e-12  # steps a hair below max_speed * dt so rounding cannot exceed it


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class _StaticDistance:
    """``D(q)``: the signed distance to the nearest obstacle of a map or to the edge of its bounds.

    Exact, and fast on maps with many obstacles: the bounds are cut into cells of about
    :data:`CELL_SIZE`, and a cell with centre ``z`` and half-diagonal ``h`` keeps only the
    obstacles ``k`` with ``d_k(z) <= min_j d_j(z) + 2 h``. Any other obstacle is farther than
    ``min_j d_j(z) + h`` from every point ``q`` of the (closed) cell, while the nearest one at
    ``z`` is within that of ``q`` (each ``d_k`` is 1-Lipschitz), so it is never the nearest at
    ``q``. Points outside the bounds use the nearest cell; there the obstacle part may be too
    large, but the edge term is already negative.
    """

    def __init__(self, world_map: WorldMap):
        self.bounds = b = np.asarray(world_map.bounds, dtype=float)
        C, B = world_map.circles, world_map.boxes
        n_c = len(C)
        far = 1e9  # padding obstacle: finite, so no inf * 0 below
        circ = np.vstack([C, [[far, far, 1.0]]])
        box = np.vstack([np.column_stack([B[:, :4], np.cos(B[:, 4]), np.sin(B[:, 4])]), [[far, far, 1, 1, 1, 0]]])
        size = np.array([b[1] - b[0], b[3] - b[2]])
        shape = (1, 1) if world_map.n_obstacles <= DENSE_OBSTACLES else np.maximum(np.ceil(size / CELL_SIZE), 1)
        nx, ny = (int(v) for v in shape)
        self._shape = (nx, ny)
        self._cell = size / [nx, ny]
        if (nx, ny) == (1, 1):
            keep = np.ones((1, world_map.n_obstacles), dtype=bool)
        else:
            i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
            z = b[[0, 2]] + (np.stack([i.ravel(), j.ravel()], axis=1) + 0.5) * self._cell
            d = world_map.obstacle_distances(z)
            keep = d <= d.min(axis=1, keepdims=True) + float(np.hypot(*self._cell)) + 1e-9  # 2 h: the diagonal
        self._circ = self._lists(keep[:, :n_c], circ)
        self._box = self._lists(keep[:, n_c:], box)

    @staticmethod
    def _lists(keep: np.ndarray, table: np.ndarray) -> np.ndarray:
        """``(cells, k, cols)`` rows of ``table`` kept per cell, padded with its last row."""
        k = max(int(keep.sum(axis=1).max()) if keep.size else 0, 1)
        idx = np.full((len(keep), k), len(table) - 1)
        for c, row in enumerate(keep):
            sel = np.flatnonzero(row)
            idx[c, : len(sel)] = sel
        return table[idx]

    def _gather(self, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        nx, ny = self._shape
        if nx * ny == 1:
            return self._circ[0][None], self._box[0][None]
        x0, _, y0, _ = self.bounds
        i = np.clip(((P[:, 0] - x0) / self._cell[0]).astype(int), 0, nx - 1)
        j = np.clip(((P[:, 1] - y0) / self._cell[1]).astype(int), 0, ny - 1)
        cell = i * ny + j
        return self._circ[cell], self._box[cell]

    def _edges(self, P: np.ndarray) -> np.ndarray:
        x0, x1, y0, y1 = self.bounds
        return np.stack([P[:, 0] - x0, x1 - P[:, 0], P[:, 1] - y0, y1 - P[:, 1]], axis=1)

    def __call__(self, P: np.ndarray) -> np.ndarray:
        circ, box = self._gather(P)
        px, py = P[:, 0, None], P[:, 1, None]
        dc = np.hypot(px - circ[..., 0], py - circ[..., 1]) - circ[..., 2]
        rx, ry = px - box[..., 0], py - box[..., 1]
        c, s = box[..., 4], box[..., 5]
        qx = np.abs(rx * c + ry * s) - box[..., 2]
        qy = np.abs(ry * c - rx * s) - box[..., 3]
        db = np.hypot(np.maximum(qx, 0.0), np.maximum(qy, 0.0)) + np.minimum(np.maximum(qx, qy), 0.0)
        return np.minimum(self._edges(P).min(axis=1), np.minimum(dc.min(axis=1), db.min(axis=1)))

    def detail(self, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signed distances ``(N, k)`` to the edges of the bounds and the candidate obstacles of
        each point's cell (their minimum is ``D``), and the unit gradients ``(N, k, 2)``
        (pointing away from the obstacle; at a box's centre, any unit vector)."""
        circ, box = self._gather(P)
        n = len(P)
        px, py = P[:, 0, None], P[:, 1, None]
        cx, cy = px - circ[..., 0], py - circ[..., 1]
        rc = np.maximum(np.hypot(cx, cy), 1e-300)
        dc = rc - circ[..., 2]
        gc = np.stack([cx / rc, cy / rc], axis=-1)
        rx, ry = px - box[..., 0], py - box[..., 1]
        c, s = box[..., 4], box[..., 5]
        lx, ly = rx * c + ry * s, ry * c - rx * s
        qx, qy = np.abs(lx) - box[..., 2], np.abs(ly) - box[..., 3]
        ox, oy = np.maximum(qx, 0.0), np.maximum(qy, 0.0)
        out = np.hypot(ox, oy)
        db = out + np.minimum(np.maximum(qx, qy), 0.0)
        # Outside: towards the nearest boundary point; inside: the normal of the nearest side.
        inside_x = qx >= qy
        ux = np.where(out > 0, ox / np.maximum(out, 1e-300), inside_x.astype(float)) * np.where(lx < 0, -1.0, 1.0)
        uy = np.where(out > 0, oy / np.maximum(out, 1e-300), (~inside_x).astype(float)) * np.where(ly < 0, -1.0, 1.0)
        gb = np.stack([ux * c - uy * s, ux * s + uy * c], axis=-1)
        ge = np.broadcast_to(np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]]), (n, 4, 2))
        circ_n, box_n = np.broadcast_to(gc, (n,) + gc.shape[1:]), np.broadcast_to(gb, (n,) + gb.shape[1:])
        d = np.concatenate(
            [self._edges(P), np.broadcast_to(dc, (n, dc.shape[1])), np.broadcast_to(db, (n, db.shape[1]))], 1
        )
        return d, np.concatenate([ge, circ_n, box_n], axis=1)


def _check_count(count) -> int:
    if not isinstance(count, int | np.integer) or isinstance(count, bool) or count < 0:
        raise ConfigError(f"movers must be an integer >= 0, got {count!r}")
    return int(count)


def _check_keep_out(keep_out) -> np.ndarray:
    K = np.zeros((0, 3)) if keep_out is None else np.asarray(keep_out, dtype=float)
    if K.size == 0:
        return np.zeros((0, 3))
    K = np.atleast_2d(K)
    if K.ndim != 2 or K.shape[1] != 3 or not np.all(np.isfinite(K)) or np.any(K[:, 2] < 0):
        raise ConfigError(f"keep_out must be (x, y, r) rows with finite values and r >= 0, got shape {K.shape}")
    return K


class Movers:
    """``count`` disks walking smooth random paths through the free space of ``world_map``.

    Args:
        world_map: the static obstacles and the bounds the movers stay in.
        count: number of movers (option ``movers``), an integer >= 0.
        max_speed: speed bound, m/s (option ``mover_speed``).
        radius: disk radius, m (option ``mover_radius``).
        clearance: distance every disk keeps from static obstacles and the edge of the bounds, m.
        keep_out: ``(K, 3)`` disks ``(x, y, r)`` no mover's disk overlaps at ``t = 0``.
        rng: seeds the movers (one draw at construction; the paths do not depend on query order).
        dt: time between knots, s.

    Raises:
        ConfigError: for an invalid option (named), or when free space is too small to place a
            mover in :data:`PLACEMENT_ATTEMPTS` attempts.

    Queries: :meth:`state` and :meth:`positions` at any ``t >= 0``, :meth:`knots` for all knots
    up to a time. Attributes: :attr:`knot_margin` (the distance every knot keeps from static
    obstacles), :attr:`slides` and :attr:`stops` (how often the margin check had to act). The
    guarantees are in the module docstring.
    """

    def __init__(
        self,
        world_map: WorldMap,
        count: int,
        max_speed: float,
        radius: float = 0.25,
        clearance: float = 0.05,
        keep_out: Sequence[Sequence[float]] | np.ndarray | None = None,
        rng: np.random.Generator | None = None,
        *,
        dt: float = DT,
    ):
        if not isinstance(world_map, WorldMap):
            raise ConfigError(f"world_map must be an envs.world_map.WorldMap, got {type(world_map).__name__}")
        self._n = n = _check_count(count)
        self._vmax = check_number("mover_speed", max_speed)
        self._radius = check_number("mover_radius", radius)
        self._clearance = check_number("mover_clearance", clearance, allow_zero=True)
        self._dt = check_number("dt", dt)
        keep = _check_keep_out(keep_out)
        if rng is None:
            rng = np.random.default_rng()
        # A private stream: the lazily computed knots must not depend on who else draws from rng.
        self._rng = np.random.default_rng(int(rng.integers(0, 2**63 - 1)))
        self._field = _StaticDistance(world_map)
        self._step_cap = self._vmax * self._dt * _SPEED_SAFETY
        #: distance every knot keeps from static obstacles (see the module docstring)
        self.knot_margin = self._radius + self._clearance + 0.5 * self._vmax * self._dt
        self._accel = self._vmax / ACCEL_TIME

        start = self._place(keep)
        g = self._rng
        self._pref = g.uniform(0.6, 1.0, n) * self._vmax
        self._side = np.where(g.random(n) < 0.5, -1.0, 1.0)  # preferred way round an obstacle met head-on
        self._influence = 0.4 + self._pref / TURN_RATE  # start turning about a turning radius early
        self._pool = self._goal_pool(start)
        self._pos = start.copy()
        self._goal = np.zeros((n, 2))
        self._deadline = np.zeros(n)
        self._time = 0.0
        self._new_goals(np.ones(n, dtype=bool))
        to_goal = self._goal - self._pos
        self._heading = np.arctan2(to_goal[:, 1], to_goal[:, 0])
        self._speed = self._pref.copy()  # a plaza at t = 0 is already walking
        #: steering periods in which a mover slid along an obstacle / stood still (diagnostics)
        self.slides = 0
        self.stops = 0

        self._anchor, self._anchor_time = start.copy(), np.zeros(n)
        self._P = np.empty((1024, n, 2))
        self._V = np.empty((1024, n, 2))
        self._P[0] = start
        self._knots = 1  # knots whose position is known; segments 0 .. knots - 2 are complete

    # ------------------------------------------------------------------------------------------
    @property
    def count(self) -> int:
        return self._n

    @property
    def max_speed(self) -> float:
        """The speed bound, m/s: ``|v| <= max_speed`` at every time."""
        return self._vmax

    @property
    def radius(self) -> float:
        return self._radius

    @property
    def clearance(self) -> float:
        """Distance every mover's disk keeps from static obstacles and the edge of the bounds."""
        return self._clearance

    @property
    def dt(self) -> float:
        return self._dt

    # ------------------------------------------------------------------------------------------
    def _place(self, keep: np.ndarray) -> np.ndarray:
        x0, x1, y0, y1 = self._field.bounds
        m = self.knot_margin
        out = np.zeros((self._n, 2))
        half = np.array([x1 - x0, y1 - y0]) / 2
        lo, hi = np.array([x0, y0]) + np.minimum(m, half), np.array([x1, y1]) - np.minimum(m, half)
        for i in range(self._n):
            cand = self._rng.uniform(lo, hi, (PLACEMENT_ATTEMPTS, 2))
            ok = self._field(cand) >= m
            if len(keep):
                gap = np.hypot(cand[:, None, 0] - keep[None, :, 0], cand[:, None, 1] - keep[None, :, 1])
                ok &= np.all(gap >= keep[None, :, 2] + self._radius, axis=1)
            if not ok.any():
                raise ConfigError(
                    f"free space is too small to place mover {i} of {self._n} (radius {self._radius} m, "
                    f"keeping {m - self._radius:.3f} m from obstacles) in {PLACEMENT_ATTEMPTS} attempts: "
                    "use fewer or smaller movers, a smaller clearance or keep_out, or a larger world"
                )
            out[i] = cand[np.argmax(ok)]
        return out

    def _goal_pool(self, start: np.ndarray) -> np.ndarray:
        x0, x1, y0, y1 = self._field.bounds
        cand = self._rng.uniform([x0, y0], [x1, y1], (GOAL_POOL, 2))
        pool = cand[self._field(cand) >= self.knot_margin + GOAL_MARGIN]
        # The starts are free too: a world with too little room for margins still has goals.
        return pool if len(pool) >= 8 else np.vstack([pool, start])

    def _new_goals(self, need: np.ndarray) -> None:
        idx = np.flatnonzero(need)
        if idx.size == 0 or len(self._pool) == 0:
            return
        cand = self._pool[self._rng.integers(0, len(self._pool), (idx.size, 4))]  # (m, 4, 2)
        dist = np.linalg.norm(cand - self._pos[idx, None, :], axis=2)
        far = dist >= MIN_GOAL_DISTANCE
        pick = np.where(far.any(axis=1), np.argmax(far, axis=1), np.argmax(dist, axis=1))
        rows = np.arange(idx.size)
        self._goal[idx] = cand[rows, pick]
        # Time for the walk at half the preferred speed, plus a little: then it counts as stuck.
        self._deadline[idx] = self._time + dist[rows, pick] / (0.5 * self._pref[idx]) + 3.0

    def _distance_and_normal(self, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``D`` at ``P`` and the unit gradient of its nearest term (pointing away from it)."""
        d, g = self._field.detail(P)
        k = np.argmin(d, axis=1)
        rows = np.arange(len(P))
        return d[rows, k], g[rows, k]

    def _steer(self) -> tuple[np.ndarray, np.ndarray]:
        """The heading law at the current knot: the desired headings, and ``D`` there."""
        pos = self._pos
        moved = np.linalg.norm(pos - self._anchor, axis=1) > STUCK_DISTANCE
        self._anchor[moved], self._anchor_time[moved] = pos[moved], self._time
        to_goal = self._goal - pos
        dist = np.linalg.norm(to_goal, axis=1)
        stuck = self._time - self._anchor_time > STUCK_TIME
        need = (dist < GOAL_REACHED) | (self._time >= self._deadline) | stuck
        if need.any():
            self._new_goals(need)
            self._anchor[stuck], self._anchor_time[stuck] = pos[stuck], self._time
            to_goal = self._goal - pos
            dist = np.linalg.norm(to_goal, axis=1)
        e = to_goal / np.maximum(dist, 1e-9)[:, None]
        dk, gk = self._field.detail(pos)
        nearest = np.argmin(dk, axis=1)
        d = dk.min(axis=1)
        # Within its band (weight 0 at the outer edge, 1 at the knot margin) the nearest obstacle
        # turns the mover round it; in the inner band every obstacle pushes it off, so that the
        # pushes add up to a way out of a wedge between two of them.
        rows = np.arange(len(pos))
        wk = np.clip(1.0 - (dk - self.knot_margin) / self._influence[:, None], 0.0, 1.0)
        nrm, w = gk[rows, nearest], wk[rows, nearest]
        push = ((2.0 * np.maximum(wk - 0.6, 0.0))[..., None] * gk).sum(axis=1)
        into = np.minimum((e * nrm).sum(axis=1), 0.0)  # < 0 when the goal lies behind the obstacle
        perp = np.stack([-nrm[:, 1], nrm[:, 0]], axis=1)
        across = (perp * e).sum(axis=1)
        # Keep the way round unless the goal is clearly on the other side (no dithering head-on).
        side = self._side = np.where(np.abs(across) > 0.1, np.sign(across), self._side)
        # Trade the component into the obstacle for a tangential one.
        e = e + (w * -into)[:, None] * (nrm + side[:, None] * perp) + push
        return np.arctan2(e[:, 1], e[:, 0]), d

    def _macro_step(self) -> None:
        """Steer once, then roll heading and speed out for :data:`STEER_KNOTS` knots.

        A mover at distance ``d`` from the static obstacles cannot lose more than ``j * cap`` of
        it in ``j`` steps of length ``<= cap`` (``D`` is 1-Lipschitz), so movers with
        ``d - STEER_KNOTS * cap >= knot_margin`` need no check; the others are checked at every
        knot, and from its first failing knot on a mover slides or stands still
        (:meth:`_repair`).
        """
        M, dt, cap = STEER_KNOTS, self._dt, self._step_cap
        want, d = self._steer()
        err = _wrap(want - self._heading)
        j = np.arange(1, M + 1)[:, None] * dt  # (M, 1)
        heading = self._heading + np.clip(err, -TURN_RATE * j, TURN_RATE * j)  # (M, N)
        target = self._pref * (0.25 + 0.75 * np.maximum(np.cos(err), 0.0))
        speed = np.clip(
            self._speed + np.clip(target - self._speed, -2.0 * self._accel * j, self._accel * j), 0.0, self._vmax
        )
        steps = (speed * dt)[..., None] * np.stack([np.cos(heading), np.sin(heading)], axis=-1)  # (M, N, 2)
        length = np.linalg.norm(steps, axis=-1)
        steps *= np.minimum(1.0, cap / np.maximum(length, 1e-300))[..., None]
        path = self._pos + np.cumsum(steps, axis=0)  # knots 1 .. M

        near = np.flatnonzero(d - M * cap < self.knot_margin)
        if near.size:
            ok = self._field(path[:, near].reshape(-1, 2)).reshape(M, near.size) >= self.knot_margin
            fail = ~ok.all(axis=0)
            if fail.any():
                self._repair(near[fail], np.argmin(ok[:, fail], axis=0), steps, path, heading, speed)
        self._append(steps, path)
        self._pos = path[-1].copy()
        self._heading = _wrap(heading[-1])
        self._speed = speed[-1].copy()
        self._time += M * dt

    def _repair(
        self, bad: np.ndarray, first: np.ndarray, steps: np.ndarray, path: np.ndarray, heading: np.ndarray,
        speed: np.ndarray,
    ) -> None:  # fmt: skip
        """Movers ``bad`` whose planned knot ``first`` (0-based) breaks the margin: from there on
        they repeat that step with its component into the obstacle removed (a slide), up to the
        first knot that would still break the margin, and then stand still on the last good knot."""
        M, dt = len(steps), self._dt
        prev = np.where((first == 0)[:, None], self._pos[bad], path[np.maximum(first - 1, 0), bad])
        _, nb = self._distance_and_normal(prev)
        s = steps[first, bad]
        s = s - np.minimum((s * nb).sum(axis=1), 0.0)[:, None] * nb
        count = np.maximum(np.arange(M)[:, None] - first[None, :] + 1, 0)  # (M, nb) slide steps by knot k
        after = count > 0
        good = np.ones((M, bad.size), dtype=bool)
        good[after] = self._field((prev[None] + count[..., None] * s[None])[after]) >= self.knot_margin
        moving = np.logical_and.accumulate(good, axis=0) & after  # slide until the first failing knot
        total = moving.sum(axis=0)
        # Stand still from the first failing knot on: those knots repeat the last checked one.
        new_path = prev[None] + np.minimum(count, total[None, :])[..., None] * s[None]
        new_steps = np.where(moving[..., None], s[None], 0.0)
        path[:, bad] = np.where(after[..., None], new_path, path[:, bad])
        steps[:, bad] = np.where(after[..., None], new_steps, steps[:, bad])
        norm = np.linalg.norm(s, axis=1)
        # A sliding mover heads along its slide; a stopped one keeps turning as the law says.
        slide_heading = np.arctan2(s[:, 1], s[:, 0])[None, :]
        heading[:, bad] = np.where(moving & (norm > 0)[None, :], slide_heading, heading[:, bad])
        speed[:, bad] = np.where(after, np.where(moving, norm[None, :] / dt, 0.0), speed[:, bad])
        self.slides += int(np.count_nonzero(total))
        self.stops += int(np.count_nonzero(total < count[-1]))

    def _append(self, steps: np.ndarray, path: np.ndarray) -> None:
        k, m = self._knots, len(steps)
        if k + m > len(self._P):
            cap = max(k + m, 2 * len(self._P))
            for name in ("_P", "_V"):
                new = np.empty((cap, self._n, 2))
                new[:k] = getattr(self, name)[:k]
                setattr(self, name, new)
        self._V[k - 1 : k - 1 + m] = steps * (1.0 / self._dt)
        self._P[k : k + m] = path
        self._knots = k + m

    def _extend(self, knots: int) -> None:
        """Compute macro steps until at least ``knots`` knots are known.

        The macro steps do not depend on ``knots``, so the path does not depend on query times."""
        if knots <= self._knots:
            return
        while self._knots < knots:
            self._macro_step()
        logger.debug("movers: %d knots, %d slides, %d stops", self._knots, self.slides, self.stops)

    # ------------------------------------------------------------------------------------------
    def _segment(self, t: float) -> tuple[int, float]:
        t = float(t)
        if not (math.isfinite(t) and t >= 0.0):
            raise InputError(f"mover time must be a finite number >= 0, got {t!r}")
        u = t / self._dt
        k = int(u)
        self._extend(k + 2)
        return k, u - k

    def positions(self, t: float) -> np.ndarray:
        """``(N, 2)`` positions at time ``t >= 0`` (seconds)."""
        k, f = self._segment(t)
        a = self._P[k]
        return a + f * (self._P[k + 1] - a)

    def state(self, t: float) -> np.ndarray:
        """``(N, 5)`` rows ``(x, y, radius, vx, vy)`` at time ``t >= 0``; the velocity is that of
        the segment ``[t_k, t_{k+1})`` containing ``t``."""
        k, f = self._segment(t)
        out = np.empty((self._n, 5))
        a = self._P[k]
        out[:, :2] = a + f * (self._P[k + 1] - a)
        out[:, 2] = self._radius
        out[:, 3:] = self._V[k]
        return out

    def knots(self, t_end: float) -> tuple[np.ndarray, np.ndarray]:
        """Knot times ``(K,)`` and positions ``(K, N, 2)`` covering ``[0, t_end]`` (for checks and plots)."""
        k, _ = self._segment(t_end)
        return np.arange(k + 2) * self._dt, self._P[: k + 2].copy()


class MoverBodies:
    """The movers as static vertical capsules in a PyBullet client, seen by ``rayTestBatch``.

    Like the tree trunks of :class:`envs.scene.BulletScene`, the capsule's straight part spans
    heights ``0 .. height``, so at every height the robot and the lidar use it is exactly a
    cylinder of ``radius``. Create them after ``BulletScene.build`` (which resets the
    simulation). Until :meth:`set_positions` they are parked far below the floor.
    """

    def __init__(self, client: int, count: int, radius: float, *, height: float = MOVER_HEIGHT, gui: bool = False):
        n = _check_count(count)
        r = check_number("mover_radius", radius)
        self.client, self.height = int(client), check_number("height", height)
        self._z = self.height / 2
        if n == 0:
            self.ids = np.zeros(0, dtype=int)
            return
        col = p.createCollisionShape(p.GEOM_CAPSULE, radius=r, height=self.height, physicsClientId=self.client)
        vis = -1
        if gui:
            vis = p.createVisualShape(
                p.GEOM_CYLINDER, radius=r, length=self.height, rgbaColor=[0.55, 0.75, 0.95, 1],
                physicsClientId=self.client,
            )  # fmt: skip
        park = [[0.0, 0.0, -100.0 - 10.0 * i] for i in range(n)]
        ids = p.createMultiBody(0, col, vis, basePosition=park[0], batchPositions=park, physicsClientId=self.client)
        self.ids = np.atleast_1d(np.asarray(ids, dtype=int))

    def set_positions(self, P: np.ndarray) -> None:
        """Move body ``i`` to the planar position ``P[i]`` (``(N, 2)``)."""
        P = np.asarray(P, dtype=float)
        if P.shape != (len(self.ids), 2) or not np.all(np.isfinite(P)):
            raise InputError(f"mover positions must be a finite ({len(self.ids)}, 2) array, got shape {P.shape}")
        z, c = self._z, self.client
        for body, (x, y) in zip(self.ids.tolist(), P.tolist(), strict=True):
            p.resetBasePositionAndOrientation(body, [x, y, z], [0.0, 0.0, 0.0, 1.0], physicsClientId=c)

    def remove(self) -> None:
        """Delete the bodies from the client."""
        for body in self.ids.tolist():
            p.removeBody(body, physicsClientId=self.client)
        self.ids = np.zeros(0, dtype=int)


def polygon_circle_distance(polygon_vertices: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Signed distance ``(N,)`` from a convex polygon to each disk: the distance from the centre
    to the polygon minus the radius, where a centre inside the polygon has minus its distance to
    the boundary; negative exactly when they overlap.

    Args:
        polygon_vertices: ``(K, 2)``, ``K >= 3``, of a convex polygon (counter-clockwise; a
            clockwise order is accepted and reversed).
        centres: ``(N, 2)`` disk centres.
        radii: ``(N,)`` (or a scalar) radii ``>= 0``.

    Raises:
        InputError: for wrong shapes, NaN or inf, negative radii or a degenerate polygon.
    """
    V = np.asarray(polygon_vertices, dtype=float)
    C = np.asarray(centres, dtype=float)
    if C.ndim == 1:
        C = C[None]
    if V.ndim != 2 or V.shape[1] != 2 or len(V) < 3 or not np.isfinite(V).all():
        raise InputError(f"polygon_vertices must be a finite (K, 2) array with K >= 3, got shape {V.shape}")
    if C.ndim != 2 or C.shape[1] != 2 or not np.isfinite(C).all():
        raise InputError(f"centres must be a finite (N, 2) array, got shape {C.shape}")
    r = np.asarray(radii, dtype=float)
    if r.ndim == 0:
        r = np.full(len(C), float(r))
    if r.shape != (len(C),) or not np.isfinite(r).all() or (r < 0).any():
        raise InputError(f"radii must be {len(C)} finite numbers >= 0, got shape {np.shape(radii)}")
    Vx, Vy = V[:, 0], V[:, 1]
    nxt = np.r_[1 : len(V), 0]
    Ex, Ey = Vx[nxt] - Vx, Vy[nxt] - Vy
    area2 = float((Vx * Vy[nxt] - Vx[nxt] * Vy).sum())
    if not area2 > 0:
        if area2 < 0:  # clockwise: the same polygon counter-clockwise
            return polygon_circle_distance(V[::-1], C, r)
        raise InputError("polygon_vertices span no area")
    L2 = Ex * Ex + Ey * Ey
    if (L2 == 0).any():
        raise InputError("polygon_vertices has repeated consecutive vertices")
    rx, ry = C[:, 0, None] - Vx, C[:, 1, None] - Vy  # (N, K): centre relative to each edge's start
    s = np.clip((rx * Ex + ry * Ey) / L2, 0.0, 1.0)  # the nearest point of each edge
    dx, dy = rx - s * Ex, ry - s * Ey
    seg = np.sqrt((dx * dx + dy * dy).min(axis=1))
    inside = (Ex * ry - Ey * rx >= 0).all(axis=1)  # on the inner side of every edge
    return np.where(inside, -seg, seg) - r
