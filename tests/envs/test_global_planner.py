"""Footprint-aware global routes: widths in closed form, the bottleneck of a drawn doorway, routes
that keep the robot's half width from every obstacle, and refusals that name the reason."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import envs  # noqa: F401  (registers the ids)
from envs import OccupancyMap, WorldMap
from envs.global_planner import NoRouteError, RouteMap, narrowest_passage, plan_route, robot_width
from sos_safety import Ellipse, Polygon

H = 0.05


def two_rooms(door: float, door_x: float = 2.0, wall_y: float = 3.0, thickness: float = 0.15) -> WorldMap:
    """A 6 m x 6 m area split by a wall at ``wall_y`` with a door of width ``door`` starting at ``door_x``."""
    west = (door_x / 2, wall_y, door_x / 2, thickness / 2, 0.0)
    east_len = 6.0 - door_x - door
    east = (door_x + door + east_len / 2, wall_y, east_len / 2, thickness / 2, 0.0)
    return WorldMap((0.0, 6.0, 0.0, 6.0), boxes=np.array([west, east]))


@given(st.floats(0.1, 1.5), st.floats(0.1, 1.5), st.floats(0.0, math.pi))
def test_robot_width_is_the_smaller_side_of_any_rotated_rectangle(length, width, yaw):
    c, s = math.cos(yaw), math.sin(yaw)
    corners = np.array([[length, width], [-length, width], [-length, -width], [length, -width]]) / 2
    rotated = Polygon(corners @ np.array([[c, s], [-s, c]]))
    assert robot_width(rotated) == pytest.approx(min(length, width), abs=1e-9)


def test_robot_width_of_an_ellipse_is_its_minor_axis():
    assert robot_width(Ellipse((0.4, 0.15))) == pytest.approx(0.3, abs=1e-6)


@pytest.mark.parametrize("door", [0.6, 0.8, 1.05])
def test_the_narrowest_passage_is_the_door_with_its_width(door):
    world = two_rooms(door)
    passage = narrowest_passage(world, (1.0, 1.0), (4.5, 5.0), H)
    assert passage is not None
    # Measured on the cells: the reported interval holds the true width.
    assert passage.width - 1e-9 <= door <= passage.width + math.sqrt(2) * H + 1e-9
    x, y = passage.where
    assert 2.0 <= x <= 2.0 + door and abs(y - 3.0) <= 0.15


def test_no_passage_at_all_between_closed_rooms():
    closed = WorldMap((0.0, 6.0, 0.0, 6.0), boxes=np.array([(3.0, 3.0, 3.0, 0.1, 0.0)]))
    assert narrowest_passage(closed, (1.0, 1.0), (1.0, 5.0), H) is None
    with pytest.raises(NoRouteError, match="separate parts of the map"):
        plan_route(closed, Polygon.rectangle(0.4, 0.3), (1.0, 1.0), (1.0, 5.0))


def test_a_route_goes_through_the_door_and_keeps_half_the_width_from_obstacles():
    world = two_rooms(0.8)
    robot = Polygon.rectangle(0.63, 0.3)
    route = plan_route(world, robot, (5.0, 1.0), (1.0, 5.0))
    P = route.path
    np.testing.assert_allclose(P[0], (5.0, 1.0))
    np.testing.assert_allclose(P[-1], (1.0, 5.0))
    # Sampled every 2 cm: the route crosses the wall's line inside the door only...
    pts = np.vstack([a + np.linspace(0, 1, 1 + int(np.linalg.norm(b - a) / 0.02))[:, None] * (b - a)
                     for a, b in zip(P[:-1], P[1:], strict=True)])  # fmt: skip
    near_wall = np.abs(pts[:, 1] - 3.0) <= 0.075
    assert near_wall.any() and np.all((pts[near_wall, 0] > 2.0) & (pts[near_wall, 0] < 2.8))
    # ...and the robot fits at some heading everywhere along it: the centre is at least the
    # inscribed half width from every obstacle.
    assert world.distance(pts).min() >= robot_width(robot) / 2
    assert route.length == pytest.approx(np.sum(np.linalg.norm(np.diff(P, axis=0), axis=1)))


def test_a_robot_wider_than_the_door_is_refused_naming_the_passage_and_both_widths():
    world = two_rooms(0.8)
    with pytest.raises(NoRouteError) as err:
        plan_route(world, Polygon.rectangle(0.9, 0.85), (5.0, 1.0), (1.0, 5.0))
    text = str(err.value)
    assert "0.75-0.82 m wide at (2.4" in text and "0.85 m wide at its narrowest" in text
    assert err.value.passage is not None and 2.0 <= err.value.passage.where[0] <= 2.8


def test_goal_in_an_obstacle_and_off_the_map():
    world = two_rooms(0.8)
    robot = Polygon.rectangle(0.63, 0.3)
    with pytest.raises(NoRouteError, match=r"goal \(1.00, 3.00\) is inside an obstacle"):
        plan_route(world, robot, (5.0, 1.0), (1.0, 3.0))
    with pytest.raises(ValueError, match="outside the world bounds"):
        plan_route(world, robot, (5.0, 1.0), (7.0, 3.0))


def test_repair_keeps_the_free_path_and_routes_round_the_wall():
    world = two_rooms(0.8)
    rm = RouteMap(world, Polygon.rectangle(0.63, 0.3))
    straight = np.column_stack([np.full(41, 5.0), np.linspace(1.0, 5.0, 41)])  # through the wall at x = 5
    out = rm.repair(straight)
    np.testing.assert_allclose(out[0], straight[0])
    np.testing.assert_allclose(out[-1], straight[-1])
    kept = [p for p in straight if world.distance(p[None])[0] > 0.5]
    assert all(np.min(np.linalg.norm(out - p, axis=1)) < 1e-9 for p in kept[:5])  # the free start is kept
    assert world.distance(out).min() > 0.15
    crossing = out[np.abs(out[:, 1] - 3.0) < 0.3]
    assert np.all((crossing[:, 0] > 2.0) & (crossing[:, 0] < 2.8))


@settings(max_examples=15, deadline=None)
@given(st.floats(0.2, 0.7), st.floats(0.5, 3.0))
def test_routes_exist_exactly_when_the_robot_fits_the_door(width, door_x):
    """Independent truth: a rectangle passes a straight door (turning in the open rooms) when its
    width is below the door's; the conservative check may refuse within its padding of that."""
    door = 0.8
    world = two_rooms(door, door_x=door_x)
    robot = Polygon.rectangle(0.75, width)
    rm = RouteMap(world, robot)
    try:
        rm.route((5.5, 0.7), (0.6, 5.3))
        found = True
    except NoRouteError:
        found = False
    if width >= door:
        assert not found
    elif width + 2 * rm.space.padding + 2 * H < door:
        assert found


def test_map_env_routes_through_the_doors_of_a_drawn_office(tmp_path):
    world = two_rooms(0.8)
    grid = OccupancyMap.from_world_map(world, H)
    env = gym.make("SOSNav/Map-v0", occupancy_map=grid, start=(5.0, 1.0, 0.0), goal=(1.0, 5.0, 0.0))
    try:
        path = env.unwrapped._world.path
        assert world.distance(path).min() > 0.15
        assert np.any(np.abs(path[:, 1] - 3.0) < 0.5)
    finally:
        env.close()
    straight = gym.make("SOSNav/Map-v0", occupancy_map=grid, start=(5.0, 1.0, 0.0), goal=(1.0, 5.0, 0.0),
                        global_path="straight")  # fmt: skip
    np.testing.assert_allclose(straight.unwrapped._world.path, [[5.0, 1.0], [1.0, 5.0]])
    straight.close()
    with pytest.raises(NoRouteError, match="inside an obstacle"):
        gym.make("SOSNav/Map-v0", occupancy_map=grid, start=(5.0, 1.0, 0.0), goal=(0.5, 3.0, 0.0))
    with pytest.raises(NoRouteError, match="narrowest passage"):
        gym.make("SOSNav/Map-v0", occupancy_map=grid, start=(5.0, 1.0, 0.0), goal=(1.0, 5.0, 0.0),
                 robot="rectangle:0.9x0.85")  # fmt: skip
    with pytest.raises(ValueError, match="global_path must be one of"):
        gym.make("SOSNav/Forest-v0", global_path="astar")


def test_the_forest_can_take_a_routed_global_path():
    env = gym.make("SOSNav/Forest-v0", global_path="route")
    try:
        _, info = env.reset(seed=0)
        world = env.unwrapped.world
        path = world.path
        assert len(path) > 2  # not the start-goal line
        np.testing.assert_allclose(path[0], world.start.translation)
        np.testing.assert_allclose(path[-1], world.goal.translation)
        dense = np.vstack([np.linspace(a, b, 20) for a, b in zip(path[:-1], path[1:], strict=True)])
        assert world.map.distance(dense).min() >= robot_width(env.unwrapped.robot) / 2
    finally:
        env.close()
