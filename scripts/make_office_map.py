"""Draw the example office floor plan and its routes into examples/office/.

A 20 m x 12 m office at 0.05 m per pixel, as a user would draw it: outer walls, a 1.2 m
east-west corridor, three rooms south of it and two north, 0.8 m doors, desks, cabinets and
pillars. Written:

* ``office.png``: black walls and furniture on white, row 0 at the top (ROS ``map_server`` order);
* ``office.pgm`` + ``office.yaml``: the same map for ``map_server`` (origin (0, 0), negate 0);
* ``office_route.csv``: six corner waypoints ``t,x,y,yaw`` from the south-west room, through its
  door, along the corridor and through the north-east room's door, each yaw facing the next leg;
* ``office_goal_in_desk.csv``: the same route ending inside a desk;
* ``wide_robot.toml``: a 0.9 m x 0.85 m robot, too wide for the 0.8 m doors.

    python scripts/make_office_map.py [--out examples/office]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

RESOLUTION = 0.05  # m per pixel
WIDTH, HEIGHT = 20.0, 12.0  # m
WALL = 0.15  # m
CORRIDOR = (5.4, 6.6)  # y range of the corridor's free space, m (1.2 m)
DOOR = 0.8  # m

#: Doors in the corridor walls: (x of the door's west jamb, "south" | "north").
DOORS = ((3.0, "south"), (9.6, "south"), (16.0, "south"), (5.0, "north"), (14.0, "north"))
#: Walls between rooms: x of the wall's west face and the side of the corridor.
ROOM_WALLS = ((7.0, "south"), (13.0, "south"), (10.0, "north"))
#: Furniture as (x_min, y_min, x_max, y_max), m: desks 1.4 m x 0.7 m, cabinets, pillars.
FURNITURE = (
    # south-west room
    (0.8, 0.8, 2.2, 1.5),
    (4.6, 0.8, 6.0, 1.5),
    (0.15, 3.2, 0.75, 4.6),  # cabinet on the west wall
    (5.0, 3.0, 5.3, 3.3),  # pillar
    # south-middle room
    (8.0, 1.0, 9.4, 1.7),
    (10.6, 1.0, 12.0, 1.7),
    (8.0, 3.0, 9.4, 3.7),
    (10.6, 3.0, 12.0, 3.7),
    # south-east room: a meeting table
    (15.0, 1.5, 18.0, 3.0),
    # north-west room
    (1.0, 8.0, 2.4, 8.7),
    (1.0, 10.0, 2.4, 10.7),
    (6.0, 9.0, 7.4, 9.7),
    (8.5, 11.25, 9.85, 11.85),  # cabinet on the north wall
    (4.0, 8.2, 4.3, 8.5),  # pillar
    # north-east room
    (11.0, 8.0, 12.4, 8.7),
    (17.5, 7.2, 18.9, 7.9),
    (15.5, 9.8, 16.9, 10.5),
    (12.0, 10.5, 13.4, 11.2),
    # corridor pillars in wall niches are left out: the corridor stays 1.2 m everywhere
)
#: The route's corners (x, y); times follow at SPEED m/s and each yaw faces the next leg.
ROUTE = ((3.4, 2.5), (3.4, 6.0), (14.4, 6.0), (14.4, 8.8), (17.3, 8.8), (17.3, 10.9))
SPEED = 0.4  # m/s
#: The desk the second route ends in.
DESK_GOAL = (16.2, 10.15)


def draw() -> np.ndarray:
    """``occupied[row, col]``, row 0 at the top (largest y)."""
    nx, ny = round(WIDTH / RESOLUTION), round(HEIGHT / RESOLUTION)
    occ = np.zeros((ny, nx), dtype=bool)

    def fill(x0: float, y0: float, x1: float, y1: float, value: bool = True) -> None:
        c0, c1 = round(x0 / RESOLUTION), round(x1 / RESOLUTION)
        r0, r1 = round(y0 / RESOLUTION), round(y1 / RESOLUTION)
        occ[ny - r1 : ny - r0, c0:c1] = value  # image rows count down from the top

    fill(0, 0, WIDTH, WALL)
    fill(0, HEIGHT - WALL, WIDTH, HEIGHT)
    fill(0, 0, WALL, HEIGHT)
    fill(WIDTH - WALL, 0, WIDTH, HEIGHT)
    south_wall = (CORRIDOR[0] - WALL, CORRIDOR[0])
    north_wall = (CORRIDOR[1], CORRIDOR[1] + WALL)
    fill(0, south_wall[0], WIDTH, south_wall[1])
    fill(0, north_wall[0], WIDTH, north_wall[1])
    for x, side in DOORS:
        y0, y1 = south_wall if side == "south" else north_wall
        fill(x, y0, x + DOOR, y1, False)
    for x, side in ROOM_WALLS:
        y0, y1 = (0.0, south_wall[0]) if side == "south" else (north_wall[1], HEIGHT)
        fill(x, y0, x + WALL, y1)
    for box in FURNITURE:
        fill(*box)
    return occ


def route_rows(corners) -> np.ndarray:
    """``(t, x, y, yaw)`` rows: times at SPEED along the corners, each yaw facing the next leg."""
    P = np.asarray(corners, dtype=float)
    legs = np.diff(P, axis=0)
    t = np.concatenate([[0.0], np.cumsum(np.hypot(*legs.T))]) / SPEED
    yaw = np.arctan2(legs[:, 1], legs[:, 0])
    yaw = np.concatenate([yaw, yaw[-1:]])
    return np.column_stack([t, P, yaw])


def write_csv(path: Path, rows: np.ndarray, comment: str) -> None:
    lines = [f"# {comment}", "t,x,y,yaw"] + [f"{t:.3f},{x:.3f},{y:.3f},{yaw:.6f}" for t, x, y, yaw in rows]
    path.write_text("\n".join(lines) + "\n")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", default="examples/office", help="folder (default: examples/office)")
    args = parser.parse_args(argv)
    from PIL import Image

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    occ = draw()
    pixels = np.where(occ, 0, 255).astype(np.uint8)
    Image.fromarray(pixels, mode="L").save(out / "office.png")
    Image.fromarray(pixels, mode="L").save(out / "office.pgm")
    (out / "office.yaml").write_text(
        "image: office.pgm\n"
        f"resolution: {RESOLUTION}\n"
        "origin: [0.0, 0.0, 0.0]\n"
        "negate: 0\n"
        "occupied_thresh: 0.65\n"
        "free_thresh: 0.196\n"
    )
    write_csv(out / "office_route.csv", route_rows(ROUTE), "six corners, south-west room to north-east room")
    write_csv(
        out / "office_goal_in_desk.csv",
        route_rows((*ROUTE[:-2], (DESK_GOAL[0], ROUTE[-2][1]), DESK_GOAL)),
        "the route ending inside a desk (refused before the run)",
    )
    (out / "wide_robot.toml").write_text(
        'name = "wide-bot"\n\n[shape]\ntype = "rectangle"\nlength = 0.9\nwidth = 0.85\n\n'
        "[limits]\nv_max = 0.5\nomega_max = 1.0\n"
    )
    print(f"wrote {out}/office.png ({occ.shape[1]} x {occ.shape[0]} px, {RESOLUTION} m/px), office.pgm, office.yaml,")
    print("      office_route.csv, office_goal_in_desk.csv, wide_robot.toml")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
