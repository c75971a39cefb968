"""Contacts are judged on the whole motion between control steps, not at the step's end pose only."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401  (registers the ids)
from envs import OccupancyMap
from envs.base import CONTACT_TOLERANCE, MIN_CONTROL_RATE
from sos_safety import ConfigError, Pose2D, se2_exp

RES = 0.05


def thin_wall_env(control_rate: float, wall_y: float = 0.5):
    """A 6 m x 4 m room, empty but for a 0.1 m thick wall along x at ``wall_y`` above the start."""
    occ = np.zeros((80, 120), dtype=bool)  # rows: y from the top, 0.05 m cells
    row = 80 - 1 - int(round((2.0 + wall_y) / RES))
    occ[row - 1 : row + 1, 20:100] = True  # two cells: 0.1 m
    grid = OccupancyMap(occ, RES, (0.0, 0.0))
    env = gym.make(
        "SOSNav/Map-v0",
        occupancy_map=grid,
        start=(3.0, 2.0, 0.0),
        goal=(3.0, 3.5, 0.0),
        control_rate=control_rate,
        max_episode_steps=10,
    )
    return env, grid


def test_a_step_at_the_lowest_rate_jumps_a_thin_wall_and_the_contact_is_counted():
    """At 1 Hz a sideways step of 0.5 m carries the 0.3 m wide rectangle from below the wall to
    above it: the end pose touches nothing, the motion went through the wall."""
    env, grid = thin_wall_env(MIN_CONTROL_RATE, wall_y=0.2)
    (wall,) = grid.boxes()
    wall_lo, wall_hi = wall[1] - wall[3], wall[1] + wall[3]
    obs, info = env.reset(seed=0)
    assert info["collisions"] == 0 and info["clearance"] > 0
    u = env.unwrapped
    assert u.control_dt == 1.0
    start_fp = info["pose"].transform(u._footprint)
    end_fp = info["pose"].compose(se2_exp((0.0, 0.5, 0.0), u.control_dt)).transform(u._footprint)
    # The start pose is below the wall, the end pose above it: an end-pose check sees nothing.
    assert start_fp[:, 1].max() < wall_lo and end_fp[:, 1].min() > wall_hi
    _, _, _, _, info = env.step(np.array([0.0, 0.5, 0.0]))
    assert info["pose"].y == pytest.approx(2.5)
    assert u._scene.clearance(info["pose"], u.robot.radius) > 0.0  # nothing at the end pose ...
    assert info["collision"] and info["collisions"] == 1  # ... but the motion crossed the wall
    assert info["clearance"] < 0.0  # the smallest clearance over the step
    assert info["penetration"] > 0.04  # the wall was deep inside the body at some instant
    env.close()


def test_the_motion_check_finds_every_contact_deeper_than_the_tolerance():
    """Random constant twists near the wall: the env's verdict against a dense brute-force sweep
    of the footprint polygon against the wall's rectangle (an independent geometric truth)."""
    rng = np.random.default_rng(7)
    env, grid = thin_wall_env(5.0, wall_y=0.5)
    u = env.unwrapped
    (wall,) = grid.boxes()
    wall_lo, wall_hi = wall[1] - wall[3], wall[1] + wall[3]
    checked = 0
    touched = 0
    for _ in range(60):
        env.reset(seed=0)
        twist = np.array([rng.uniform(-0.5, 0.5), rng.uniform(0.0, 0.5), rng.uniform(-1.0, 1.0)])
        start = Pose2D(3.0, 2.0 + rng.uniform(0.0, 0.3), rng.uniform(-math.pi, math.pi))
        u.pose = start
        u._scene.set_robot_pose(start)
        u._judge_contact_at_rest()
        if u._clearance <= 0:
            continue
        # the true deepest overlap along the motion, by sampling densely: the wall is a slab in y
        depth = 0.0
        for t in np.linspace(0.0, u.control_dt, 801):
            pts = start.compose(se2_exp(twist, t)).transform(u._footprint)
            lo, hi = pts[:, 1].min(), pts[:, 1].max()
            depth = max(depth, min(hi - wall_lo, wall_hi - lo))
        u.pose = start.compose(se2_exp(twist, u.control_dt))
        u._scene.set_robot_pose(u.pose)
        verdict = u._judge_contact(start, [(twist, u.control_dt)])
        if depth > CONTACT_TOLERANCE + 1e-4:
            assert verdict.touching, (twist, start, depth)
            touched += 1
        if depth < -0.01:  # clearly apart all along: no contact reported
            assert not verdict.touching
        checked += 1
    assert checked >= 30 and 5 <= touched <= checked - 5  # both verdicts exercised
    env.close()


def test_control_rate_below_the_minimum_is_refused():
    with pytest.raises(ConfigError, match="control_rate"):
        gym.make("SOSNav/Forest-v0", control_rate=0.5)
    with pytest.raises(ConfigError, match="omega_max"):
        gym.make("SOSNav/Forest-v0", control_rate=1.0, omega_max=3.5)
