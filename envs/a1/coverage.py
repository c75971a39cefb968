"""How far the walking A1's links reach outside a rectangular footprint (``scripts/a1_footprint_coverage.py``).

:func:`measure_walk` stands the A1 up on a flat plane, plays a command schedule on its trot
controller and, after **every physics step**, places the rectangle at the trunk's planar pose
(:attr:`envs.a1.A1State.planar_pose`: the trunk link origin and the heading, where
``SOSNav/IndoorA1-v0`` puts its footprint) and measures, over every point of every link's
collision geometry (:class:`envs.a1.body.BodyGeometry`, exact for the A1's boxes, convex meshes
and spheres), the largest signed distance outside the rectangle
(:func:`envs.a1.body.rectangle_excess`; negative: the whole body is inside with that margin).
The footprint is a vertical prism, so only the floor projection matters (the whole A1 is below
the 1 m obstacles). It also measures the body's reach forward, backward, left and right of the
trunk frame (the smallest covering rectangle) and the largest displacement of a geometry point
from one physics step to the next (what a contact check run once per physics step can miss).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

import numpy as np

from .body import LINK_GROUPS, BodyGeometry, planar_extent, planar_points, rectangle_excess
from .evaluation import is_fallen
from .sim import A1Simulation

#: Directions of :attr:`Coverage.extent`: reach forward (+x), backward, left (+y), right.
DIRECTIONS: tuple[str, ...] = ("front", "rear", "left", "right")


@dataclasses.dataclass(frozen=True)
class Coverage:
    """What one walk measured (all m, trunk planar frame, maxima over every physics step).

    Attributes:
        excess: largest signed distance outside the rectangle reached by each link group
            (:data:`envs.a1.body.LINK_GROUPS`) and by ``"all"``.
        extent: ``(4,)`` largest reach of the body front, rear, left, right (:data:`DIRECTIONS`).
        group_extent: the same per link group.
        step_motion: largest displacement of any geometry point between two physics steps.
        worst_link: the link that reached furthest outside the rectangle.
        steps: physics steps measured; ``falls``: 1 if the walk ended in a fall, else 0.
    """

    excess: dict[str, float]
    extent: np.ndarray
    group_extent: dict[str, np.ndarray]
    step_motion: float
    worst_link: str
    steps: int
    falls: int


def measure_walk(
    schedule: Sequence[tuple[float, tuple[float, float, float]]],
    footprint: tuple[float, float],
    *,
    stand_up: float = 1.5,
    sim: A1Simulation | None = None,
    on_step: Callable[[], None] | None = None,
) -> Coverage:
    """Walk ``schedule`` (``(duration s, (vx, vy, wz))`` segments, played in order after a
    ``stand_up`` s stand-up) and measure every physics step against the rectangle ``footprint``
    = ``(length, width)`` centred on the trunk's planar pose (module docs). ``on_step`` is called
    after each measured step (progress bars). The walk stops at a fall (``falls`` = 1)."""
    length, width = (float(v) for v in footprint)
    if not (length > 0 and width > 0):
        raise ValueError(f"footprint must be (length, width) > 0, got {footprint!r}")
    own = sim is None
    sim = sim or A1Simulation()
    try:
        sim.reset()
        for _ in range(round(stand_up / sim.time_step)):
            sim.step()
        geometry = BodyGeometry.of(sim.client, sim.robot.body)
        masks = {g: geometry.group_mask(g) for g in LINK_GROUPS}
        excess = {g: -np.inf for g in (*LINK_GROUPS, "all")}
        group_extent = {g: np.full(4, -np.inf) for g in LINK_GROUPS}
        worst_per_link = np.full(len(geometry.links), -np.inf)
        step_motion, steps, falls = 0.0, 0, 0
        previous = geometry.world_points()
        for duration, command in schedule:
            sim.controller.set_command(*command)
            for _ in range(round(duration / sim.time_step)):
                sim.step()
                steps += 1
                st = sim.robot.read_state()
                world = geometry.world_points()
                step_motion = max(step_motion, float(np.linalg.norm(world - previous, axis=1).max()))
                previous = world
                xy = planar_points(world, *st.planar_pose)
                e = rectangle_excess(xy, geometry.radii, length / 2, width / 2)
                np.maximum.at(worst_per_link, geometry.owner, e)
                for g, m in masks.items():
                    excess[g] = max(excess[g], float(e[m].max()))
                    group_extent[g] = np.maximum(group_extent[g], planar_extent(xy[m], geometry.radii[m]))
                if on_step is not None:
                    on_step()
                if is_fallen(st.position[2], st.rpy[0], st.rpy[1]):
                    falls = 1
                    break
            if falls:
                break
        excess["all"] = max(excess[g] for g in LINK_GROUPS)
        extent = np.max(np.stack(list(group_extent.values())), axis=0)
        return Coverage(
            excess=excess,
            extent=extent,
            group_extent=group_extent,
            step_motion=step_motion,
            worst_link=geometry.names[int(np.argmax(worst_per_link))],
            steps=steps,
            falls=falls,
        )
    finally:
        if own:
            sim.close()


def random_schedule(
    duration: float, hold: float, limits: tuple[float, float, float], rng: np.random.Generator
) -> list[tuple[float, tuple[float, float, float]]]:
    """Commands drawn uniformly in ``[-limits, limits]``, each held ``hold`` s, for ``duration`` s:
    the abrupt switching a safety controller produces."""
    n = max(1, int(round(duration / hold)))
    lim = np.asarray(limits, dtype=float)
    return [(hold, tuple(float(v) for v in rng.uniform(-lim, lim))) for _ in range(n)]
