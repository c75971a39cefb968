"""The acceptance loop: the SOS tracker drives each world with the env's free region and reference."""

from __future__ import annotations

import gymnasium as gym
import pytest

import envs  # noqa: F401
from agents import SOSTrackerAgent
from agents.rollout import rollout
from envs.robots import ROBOT_NAMES


def _drive(env_id, seed, **kwargs):
    env = gym.make(env_id, **kwargs)
    try:
        return rollout(env, SOSTrackerAgent.for_env(env), seed=seed)
    finally:
        env.close()


@pytest.mark.parametrize("robot", ROBOT_NAMES)
def test_every_shape_completes_the_lturn_without_collision(robot):
    episode = _drive("SOSNav/LTurn-v0", 0, robot=robot)
    assert episode.metrics["success"], episode.metrics
    assert episode.metrics["collisions"] == 0
    assert episode.uncertified_commands == 0
    assert episode.metrics["min_clearance"] > 0.0
    # The rectangle has to turn: it ends facing +y, along the second leg.
    assert abs(episode.poses[-1, 2] - 1.5707963) < 0.35


def test_rectangle_crosses_a_short_forest_without_collision():
    episode = _drive("SOSNav/Forest-v0", 0, length=14.0, width=6.0)
    assert episode.metrics["success"], episode.metrics
    assert episode.metrics["collisions"] == 0 and episode.uncertified_commands == 0


def test_noisy_lidar_still_gives_zero_collisions():
    # 1 cm range noise: faces keep three deviations more, and never less than that near the robot.
    episode = _drive("SOSNav/Forest-v0", 1, length=14.0, width=6.0, lidar_noise=0.01)
    assert episode.metrics["success"], episode.metrics
    assert episode.metrics["collisions"] == 0 and episode.metrics["min_clearance"] > 0.0


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(10))
def test_rectangle_crosses_the_forest_on_ten_seeds(seed):
    episode = _drive("SOSNav/Forest-v0", seed)
    assert episode.metrics["success"], episode.metrics
    assert episode.metrics["collisions"] == 0 and episode.uncertified_commands == 0
