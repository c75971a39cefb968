"""A user's office floor plan, end to end: sparse waypoints, doors, a goal in a desk, a robot too wide.

On examples/office (20 m x 12 m, 0.05 m per pixel, 1.2 m corridor, 0.8 m doors; drawn by
scripts/make_office_map.py) this measures and writes docs/results/office.md:

1. the six-corner route tracked with each interpolation (screw: the arcs; linear; heading);
2. the 0.9 m x 0.85 m robot and a goal inside a desk, refused before the run (wall time of the
   whole check, from the map file);
3. chattering: the goal-in-desk route run anyway (``check=False``) and a doorway case (a
   reference cutting through the wall beside a door), mode switches and the position jitter
   while holding;
4. ``SOSNav/Map-v0`` from the south-west room to the north-east room: the global route through
   the doors, goal reached, collisions;
5. the ROS ``map.yaml`` + PGM against the PNG read with explicit arguments.

    python scripts/office_acceptance.py [--out docs/results]
"""

from __future__ import annotations

import argparse
import logging
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from envs import OccupancyMap  # noqa: E402
from sos_nav.tracking import HOLD, TrackingResult, track  # noqa: E402
from sos_nav.trajectory import ReferenceTrajectory  # noqa: E402

OFFICE = ROOT / "examples" / "office"
#: The corridor walls' y bands and the doors' x ranges the route must use (scripts/make_office_map.py).
SOUTH_WALL, NORTH_WALL = (5.25, 5.4), (6.6, 6.75)
SOUTH_DOOR, NORTH_DOOR = (3.0, 3.8), (14.0, 14.8)
#: A reference from the south-west room straight at the corridor, through the wall beside the door.
DOORWAY = ([0.0, 12.0, 20.0], [(2.0, 3.0, 0.9), (5.0, 6.0, 0.0), (8.5, 6.0, 0.0)])


def crossings(poses: np.ndarray, band: tuple[float, float]) -> np.ndarray:
    """x of the driven positions inside a wall's y band."""
    inside = (poses[:, 1] >= band[0]) & (poses[:, 1] <= band[1])
    return poses[inside, 0]


def through_door(poses: np.ndarray, band, door) -> bool:
    x = crossings(poses, band)
    return bool(len(x)) and bool(np.all((x > door[0]) & (x < door[1])))


def chatter(result: TrackingResult) -> dict:
    """Mode switches (in all and the most within one intervention) and the motion while holding."""
    hold = result.mode == HOLD
    held = result.poses[hold, :2]
    jitter = float(np.max(np.linalg.norm(held - held[0], axis=1))) if len(held) else 0.0
    switch_t = result.t[1:][result.mode[1:] != result.mode[:-1]]
    per = [int(np.sum((switch_t >= iv.t_start - 1.0) & (switch_t <= iv.t_end + 1.0))) for iv in result.interventions]
    return {
        "mode switches": int(result.metrics["mode_switches"]),
        "interventions": len(result.interventions),
        "most switches in one intervention": max(per, default=0),
        "position jitter while holding (mm)": 1e3 * jitter,
        "max speed while holding (m/s)": float(result.speed[hold][1:].max()) if hold.sum() > 1 else 0.0,
    }


def timed_refusal(fn) -> tuple[str, float]:
    t0 = time.perf_counter()
    try:
        fn()
    except ValueError as err:
        return str(err), time.perf_counter() - t0
    return "NOT REFUSED", time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", default="docs/results", help="report folder (default: docs/results)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s")
    import gymnasium as gym

    from agents import SOSTrackerAgent

    t_all = time.perf_counter()
    yaml_map = OccupancyMap.load(OFFICE / "office.yaml")
    png_map = OccupancyMap.load(OFFICE / "office.png", 0.05, (0.0, 0.0))
    same = bool(np.array_equal(yaml_map.occupied, png_map.occupied)) and yaml_map.bounds == png_map.bounds

    lines = ["# A user's office floor plan", "", "`python scripts/office_acceptance.py --out docs/results`", ""]
    lines += [f"Machine: {platform.processor() or platform.machine()}, Python {platform.python_version()}.", ""]
    lines += ["Map: examples/office/office.png (400 x 240 px at 0.05 m: 20 m x 12 m, a 1.2 m corridor, 0.8 m doors, "
              "desks, cabinets, pillars), drawn by `python scripts/make_office_map.py`. Robot: the 0.63 m x 0.3 m "
              "rectangle unless said.", ""]  # fmt: skip
    lines += ["## 1. Six corner waypoints (examples/office/office_route.csv)", ""]
    lines += ["| interpolation | RMS / max position error (m) | collisions | reached the end | through both doors | "
              "catch-up (s) | mode switches | uncertified commands |", "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    routes = {}
    for mode in ("screw", "linear", "heading"):
        ref = ReferenceTrajectory.load(OFFICE / "office_route.csv", interpolation=mode)
        r = track(ref, "office", occupancy_map=yaml_map, progress=False)
        routes[mode] = r
        m = r.metrics
        doors = through_door(r.poses, SOUTH_WALL, SOUTH_DOOR) and through_door(r.poses, NORTH_WALL, NORTH_DOOR)
        lines.append(
            f"| {mode} | {m['rms_position_error']:.3f} / {m['max_position_error']:.3f} | {m['collisions']} | "
            f"{'yes' if m['reached_end'] else 'no'} | {'yes' if doors else 'no'} | {m['catch_up_time']:.1f} | "
            f"{m['mode_switches']} | {m['uncertified_commands']} |"
        )
    lines += ["", "Screw interpolation turns each leg whose yaw changes into an arc through the rooms; the reader "
              "warns about it and names the rows.", ""]  # fmt: skip

    lines += ["## 2. Refused before the run", "", "| case | message | wall time of the check (s) |", "|---|---|---|"]
    route = ReferenceTrajectory.load(OFFICE / "office_route.csv", interpolation="linear")
    desk = ReferenceTrajectory.load(OFFICE / "office_goal_in_desk.csv", interpolation="linear")

    def refuse(ref, robot):
        return timed_refusal(lambda: track(ref, "office", occupancy_map=OccupancyMap.load(OFFICE / "office.yaml"),
                                           robot=robot, progress=False))  # fmt: skip

    for label, ref, robot in (("0.9 m x 0.85 m robot (wide_robot.toml), 0.8 m doors", route, "rectangle:0.9x0.85"),
                              ("goal inside a desk", desk, "rectangle")):  # fmt: skip
        message, seconds = refuse(ref, robot)
        lines.append(f"| {label} | {message} | {seconds:.2f} |")
    lines.append("")

    lines += ["## 3. Chattering", ""]
    desk_run = track(desk, "office", occupancy_map=yaml_map, progress=False, check=False)
    door_run = track(ReferenceTrajectory(*DOORWAY, interpolation="linear"), "office", occupancy_map=yaml_map,
                     progress=False)  # fmt: skip
    rows = {"goal in a desk (check=False)": chatter(desk_run), "doorway: reference through the wall": chatter(door_run)}
    keys = list(next(iter(rows.values())))
    lines += ["| case | " + " | ".join(keys) + " | collisions | reached the end |", "|---" * (len(keys) + 3) + "|"]
    for (label, row), r in zip(rows.items(), (desk_run, door_run), strict=True):
        cells = " | ".join(f"{v:.3f}" if isinstance(v, float) else str(v) for v in row.values())
        reached = "yes" if r.metrics["reached_end"] else "no"
        lines.append(f"| {label} | {cells} | {r.metrics['collisions']} | {reached} |")
    lines += ["", "The issue measured the goal-in-desk run before this change alternating time / catch-up every "
              "20 ms step for about 25 s, the robot jittering by about 1 cm at full commanded speed.", ""]  # fmt: skip

    lines += ["## 4. SOSNav/Map-v0, south-west room to north-east room", ""]
    t0 = time.perf_counter()
    env = gym.make("SOSNav/Map-v0", occupancy_map=str(OFFICE / "office.yaml"), start=(3.4, 2.5, math.pi / 2),
                   goal=(17.3, 10.9, math.pi / 2), max_episode_steps=15000)  # fmt: skip
    t_make = time.perf_counter() - t0
    path = env.unwrapped._world.path
    obs, info = env.reset(seed=0)
    agent = SOSTrackerAgent.for_env(env)
    poses = [info["pose"].as_array()]
    terminated = truncated = False
    while not (terminated or truncated):
        action, _ = agent.predict(obs, info)
        obs, _, terminated, truncated, info = env.step(action)
        poses.append(info["pose"].as_array())
    env.close()
    poses = np.asarray(poses)
    dense = np.vstack([np.linspace(a, b, 50) for a, b in zip(path[:-1], path[1:], strict=True)])
    path_doors = through_door(dense, SOUTH_WALL, SOUTH_DOOR) and through_door(dense, NORTH_WALL, NORTH_DOOR)
    driven_doors = through_door(poses, SOUTH_WALL, SOUTH_DOOR) and through_door(poses, NORTH_WALL, NORTH_DOOR)
    lines += [
        "| global path | through the doors (path / driven) | goal reached | collisions | time (s) | env made and route "
        "planned in (s) |",
        "|---|---|---|---|---|---|",
        f"| {len(path)} waypoints, {np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1)):.1f} m | "
        f"{'yes' if path_doors else 'no'} / {'yes' if driven_doors else 'no'} | "
        f"{'yes' if info.get('is_success') else 'no'} | {info['collisions']} | {(len(poses) - 1) * 0.02:.1f} | "
        f"{t_make:.2f} |",
        "",
    ]
    lines += ["## 5. ROS map_server YAML", "",
              f"examples/office/office.yaml + office.pgm against office.png with `--resolution 0.05 --origin 0,0`: "
              f"{'the same occupancy, cell for cell, and the same bounds' if same else 'DIFFERENT'} "
              f"({int(yaml_map.occupied.sum())} occupied cells of {yaml_map.occupied.size}).", ""]  # fmt: skip
    lines.append(f"Total wall time {time.perf_counter() - t_all:.0f} s.")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "office.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"report: {out / 'office.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
