"""Write the example references under ``examples/`` (``sos-nav track --trajectory ...``).

* ``forest_seed3_planned.csv``: a collision-free reference through forest seed 3: Jump Point
  Search on the true obstacles grown by ``inflation``, line-of-sight shortcut, corners rounded by
  a smoothing spline, heading along the path, 0.4 m/s with the yaw rate capped at 0.6 rad/s; the
  footprint is checked to keep ``clearance`` from every obstacle at 50 Hz samples (the inflation
  grows until it does).
* ``forest_seed3_straight.csv``: the straight line from start to goal at 0.4 m/s, heading +x,
  which runs through trees (the runner must bend it).

    python scripts/make_example_trajectories.py [--seed 3] [--out examples]
"""

from __future__ import annotations

import argparse
import logging
import math
from pathlib import Path

import numpy as np
from scipy.interpolate import splev, splprep

from envs.planning import OccupancyGrid, plan
from envs.robots import densify, footprint_polygon, make_robot
from envs.worlds import forest_world
from sos_nav.trajectory import ReferenceTrajectory
from sos_safety import Pose2D

logger = logging.getLogger(__name__)


def time_parametrize(points: np.ndarray, speed: float, yaw_rate: float) -> ReferenceTrajectory:
    """Heading along the path; each step takes the longer of its length / speed and turn / yaw_rate."""
    d = np.diff(points, axis=0)
    yaw = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    yaw = np.r_[yaw, yaw[-1]]
    dt = np.maximum(np.hypot(*d.T) / speed, np.abs(np.diff(yaw)) / yaw_rate)
    return ReferenceTrajectory(np.r_[0.0, np.cumsum(dt)], np.column_stack([points, yaw]))


def planned_reference(world, footprint: np.ndarray, speed: float, yaw_rate: float, clearance: float):
    boundary = densify(footprint, 12)
    for inflation in np.arange(0.2, 0.5, 0.04):
        occ, origin = world.map.occupancy(0.05, inflation)
        path = plan(OccupancyGrid(occ, origin, 0.05), world.start.translation, world.goal.translation)
        if path is None:
            continue
        dense = np.vstack([np.linspace(a, b, max(2, int(math.ceil(np.hypot(*(b - a)) / 0.1))), endpoint=False)
                           for a, b in zip(path[:-1], path[1:], strict=True)] + [path[-1:]])  # fmt: skip
        tck, _ = splprep(dense.T, s=len(dense) * 0.02**2, k=3)  # about 2 cm RMS off the grid path
        length = float(np.sum(np.hypot(*np.diff(dense, axis=0).T)))
        smooth = np.column_stack(splev(np.linspace(0.0, 1.0, int(length / 0.05)), tck))
        traj = time_parametrize(smooth, speed, yaw_rate)
        # The boundary suffices along a continuous motion: an obstacle must cross it to get inside.
        samples = traj.sample_many(np.arange(traj.t0, traj.t_end, 0.05))
        pts = np.vstack([Pose2D(*p).transform(boundary) for p in samples])
        worst = float(np.min(world.map.distance(pts)))
        logger.info("inflation %.2f: %.1f m, min clearance %.3f m", inflation, traj.length, worst)
        if worst >= clearance:
            return traj, inflation, worst
    raise RuntimeError("no inflation gave a reference with the requested clearance")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--speed", type=float, default=0.4)
    parser.add_argument("--clearance", type=float, default=0.03, help="m the footprint keeps from obstacles")
    parser.add_argument("--out", default="examples")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    robot = make_robot("rectangle")
    world = forest_world(np.random.default_rng(args.seed), robot)
    footprint = footprint_polygon(robot)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    traj, inflation, worst = planned_reference(world, footprint, args.speed, 0.6, args.clearance)
    traj.to_csv(out / f"forest_seed{args.seed}_planned.csv")
    print(f"planned: {len(traj)} samples, {traj.length:.2f} m in {traj.duration:.1f} s, inflation {inflation:.2f} m, "
          f"min footprint clearance {worst:.3f} m")  # fmt: skip
    straight = ReferenceTrajectory.from_path(
        np.array([world.start.translation, world.goal.translation]), args.speed, yaw=np.zeros(2)
    )
    straight.to_csv(out / f"forest_seed{args.seed}_straight.csv")
    print(f"straight: {straight.length:.2f} m in {straight.duration:.1f} s")


if __name__ == "__main__":
    main()
