"""Acceptance, full length: random policies behind the safety filter in the forest never collide."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401
from sos_safety import SafetyFilter

FORESTS = {
    "paper forest, 50 Hz": {},
    "RL forest, 10 Hz": {"length": 12.0, "width": 4.0, "density": (0.15, 0.35), "control_rate": 10.0},
}


def drive_random(env, seed: int, steps: int, hold: int) -> dict:
    """Uniform random twists, each held for ``hold`` steps (hold=1: i.i.d. uniform)."""
    env.action_space.seed(seed)
    _, info = env.reset(seed=seed)
    totals = {"collisions": 0, "uncertified": 0, "interventions": 0, "min_clearance": np.inf}
    action = env.action_space.sample()
    for k in range(steps):
        if k % hold == 0:
            action = env.action_space.sample()
        _, _, terminated, truncated, info = env.step(action)
        totals["collisions"] += int(info["collision"])
        totals["uncertified"] += int(not info["certified"])
        totals["interventions"] += int(info["filter_active"])
        totals["min_clearance"] = min(totals["min_clearance"], info["clearance"])
        if terminated or truncated:
            env.action_space.seed(seed + 1000 + k)
            env.reset()
    return totals


@pytest.mark.slow
@pytest.mark.parametrize("hold", [1, 25], ids=["iid", "held 25 steps"])
@pytest.mark.parametrize("forest", list(FORESTS))
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_policy_behind_the_filter_2000_steps(forest, seed, hold):
    env = SafetyFilter(gym.make("SOSNav/Forest-v0", **FORESTS[forest]))
    try:
        totals = drive_random(env, seed, 2000, hold)
    finally:
        env.close()
    assert totals["collisions"] == 0, totals
    assert totals["uncertified"] == 0, totals
    assert totals["min_clearance"] > 0.0, totals


WORLDS = {
    "dense forest, 1 cm noise": ("SOSNav/Forest-v0", {"length": 12.0, "width": 4.0, "density": (0.3, 0.6)}),
    "L-turn, 1 cm noise": ("SOSNav/LTurn-v0", {}),
}


@pytest.mark.slow
@pytest.mark.parametrize("robot", ["rectangle", "triangle", "diamond", "hexagon", "ellipse"])
@pytest.mark.parametrize("world", list(WORLDS))
def test_held_random_policy_behind_the_filter_every_shape(world, robot):
    env_id, kwargs = WORLDS[world]
    env = SafetyFilter(gym.make(env_id, robot=robot, control_rate=10.0, lidar_noise=0.01, **kwargs))
    try:
        totals = drive_random(env, 7, 2000, hold=25)
    finally:
        env.close()
    assert totals["collisions"] == 0 and totals["uncertified"] == 0, totals
    assert totals["interventions"] > 100, totals  # the policy did push into obstacles
