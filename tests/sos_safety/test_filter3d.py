"""The safety filter and the swept-motion certificate for 3D robots (twists (omega, v) in R^6).

Truth: the body's exact geometry along the motion sampled densely in time (box vertices and the
ellipsoid's support function are exact at each sampled pose), with the sampling error between
samples bounded by the same acceleration bound the certificate uses, so a test can fail.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from sos_safety import (
    ActionCertifier,
    Box,
    ConfigError,
    ControllerConfig,
    Ellipsoid,
    InputError,
    Polytope,
    Pose3D,
    SafeTwistController,
    certify,
    se3_exp,
)
from sos_safety.certify import certify_twist
from sos_safety.wrappers import SafetyFilter, config_for_env

ROBOTS = {"box": Box((0.5, 0.5, 0.15)), "ellipsoid": Ellipsoid((0.25, 0.25, 0.075))}
CONFIG = ControllerConfig.spatial(dt=0.1, omega_max=1.0, v_max=0.5, certify_sweep=True, Q_R=np.eye(9))


def random_region(rng: np.random.Generator, n_faces: int = 8) -> Polytope:
    """A random polyhedron around the origin, some faces a few millimetres from a 0.5 m body."""
    while True:
        A = rng.normal(size=(n_faces, 3))
        A /= np.linalg.norm(A, axis=1, keepdims=True)
        b = rng.uniform(0.30, 0.9, n_faces)
        try:
            return Polytope(np.vstack([A, np.eye(3), -np.eye(3)]), np.concatenate([b, np.full(6, 1.5)]))
        except Exception:  # degenerate draw
            continue


def min_slack_along(robot, region: Polytope, twist: np.ndarray, dt: float, n: int = 400) -> tuple[float, float]:
    """Smallest face slack of the body over ``n + 1`` poses of the motion, and the largest amount
    the slack can dip between two samples (|s''| <= |w| (|w| r + |v|), so h^2 / 8 of that)."""
    slacks = [certify(robot, region, se3_exp(twist, dt * k / n)).margin for k in range(n + 1)]
    w, v = np.linalg.norm(twist[:3]), np.linalg.norm(twist[3:])
    dip = w * (w * robot.radius + v) * (dt / n) ** 2 / 8.0
    return float(min(slacks)), float(dip)


def tight_region(robot, rng: np.random.Generator, twist: np.ndarray, dt: float) -> Polytope:
    """Faces touching the body at the start or the end of the motion, up to a few millimetres
    away: the end pose fits, and the body bulges out in between unless the slack covers it."""
    A = rng.normal(size=(14, 3))
    A = np.vstack([A / np.linalg.norm(A, axis=1, keepdims=True), np.eye(3), -np.eye(3)])
    end = se3_exp(twist, dt)
    h = np.maximum(robot.support(A), robot.support(A @ end.rotation) + A @ end.translation)
    return Polytope(A, h + rng.uniform(0.0, 4e-3, len(A)))


@pytest.mark.parametrize("name", sorted(ROBOTS))
def test_certified_twist_sweep_stays_inside(name):
    """Whatever ``certify_twist`` accepts with one sub-step, the whole motion stays inside, on
    regions made tight around the start and end poses (where an end-pose check is not enough)."""
    robot, rng = ROBOTS[name], np.random.default_rng(3)
    accepted = bulging = 0
    for _ in range(300):
        twist = np.concatenate([rng.uniform(-1.2, 1.2, 3), rng.uniform(-0.6, 0.6, 3)])
        dt = 0.1
        region = tight_region(robot, rng, twist, dt) if rng.random() < 0.7 else random_region(rng)
        if not certify(robot, region).contained:
            continue
        cert = certify_twist(robot, region, twist, dt, 1)
        low, dip = min_slack_along(robot, region, twist, dt)
        bulging += int(low < -dip and certify(robot, region, se3_exp(twist, dt)).contained)
        if cert.contained:
            accepted += 1
            assert low >= -dip - 1e-12
        # The end-pose check alone would be weaker: the sweep's margin never exceeds it.
        assert cert.margin <= certify(robot, region, se3_exp(twist, dt)).margin + 1e-15
    assert accepted > 20 and bulging >= 5  # both kinds occur (fixed seed), so the test can fail


@pytest.mark.parametrize("name", sorted(ROBOTS))
def test_controller_commands_sweep_inside(name):
    """With ``certify_sweep`` the 3D controller's command keeps the whole helix inside."""
    robot, rng = ROBOTS[name], np.random.default_rng(7)
    ctl = SafeTwistController(robot, CONFIG)
    moving = 0
    for _ in range(12):
        region = random_region(rng)
        if not certify(robot, region).contained:
            continue
        axis = rng.normal(size=3)
        ref = Pose3D(rng.uniform(-0.6, 0.6, 3), se3_exp(np.concatenate([axis, np.zeros(3)]), 0.5).rotation)
        sol = ctl.solve(ref, region)
        assert sol.certified
        if sol.found:
            moving += 1
            low, dip = min_slack_along(robot, region, sol.twist, CONFIG.dt)
            assert low >= -dip - 1e-12
    assert moving >= 5


def test_filter_passes_free_proposals_and_corrects_blocked_ones():
    robot = ROBOTS["box"]
    region = Polytope(np.vstack([np.eye(3), -np.eye(3)]), np.array([2.0, 0.4, 0.2, 0.4, 0.4, 0.2]))
    certifier = ActionCertifier(robot, CONFIG, low=-np.array([1, 1, 1, 0.5, 0.5, 0.5]), high=[1, 1, 1, 0.5, 0.5, 0.5])
    free = certifier(region, [0.0, 0.0, 0.0, 0.5, 0.0, 0.0])
    assert free.status == "passed" and not free.active and free.certified
    # Upwards: 0.125 m of room above the body, 0.05 m per step requested; then far too fast.
    blocked = certifier(region, [0.0, 0.0, 0.0, 0.0, 0.0, 3.0])  # clipped to 0.5 m/s first
    assert np.isclose(blocked.proposed[5], 0.5)
    assert blocked.certified and blocked.margin >= 0.0
    # A roll in a slab only 0.4 m tall: the 0.5 m wide body cannot roll a full step there.
    roll = certifier(region, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert roll.certified
    low, dip = min_slack_along(robot, region, roll.action, CONFIG.dt)
    assert low >= -dip - 1e-12
    with pytest.raises(InputError, match="shape"):
        certifier(region, [0.0, 0.0, 0.5])
    with pytest.raises(InputError, match="NaN"):
        certifier(region, [np.nan] * 6)
    assert [r.status for r in certifier.certify_batch([region, region], np.zeros((2, 6)))] == ["passed"] * 2


class _Box3DEnv(gym.Env):
    """A 3D body in a fixed box-shaped room; the free region is the room in the body frame."""

    def __init__(self, robot):
        self.robot, self.control_dt = robot, 0.1
        high = np.array([1.0, 1.0, 1.0, 0.5, 0.5, 0.5])
        self.action_space = spaces.Box(-high, high, dtype=np.float64)
        self.observation_space = spaces.Box(-np.inf, np.inf, (3,), dtype=np.float64)
        self.room = Polytope(np.vstack([np.eye(3), -np.eye(3)]), np.array([3.0, 0.5, 0.3, 0.5, 0.5, 0.3]))

    def _info(self):
        return {"free_region": self.room.transform(self.pose), "pose": self.pose}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pose = Pose3D()
        return self.pose.translation.copy(), self._info()

    def step(self, action):
        self.pose = self.pose.compose(se3_exp(np.asarray(action, dtype=float), self.control_dt))
        return self.pose.translation.copy(), 0.0, False, False, self._info()


@pytest.mark.parametrize("name", sorted(ROBOTS))
def test_safety_filter_keeps_a_random_policy_inside(name):
    robot = ROBOTS[name]
    env = SafetyFilter(_Box3DEnv(robot))
    cfg = env.config
    assert cfg.dim == 3 and cfg.certify_sweep and cfg.v_max == 0.5 and cfg.omega_max == 1.0
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    room = env.unwrapped.room
    for _ in range(60):
        pose = env.unwrapped.pose
        _, _, _, _, info = env.step(env.action_space.high * rng.uniform(-1, 1, 6))
        assert info["certified"]
        # the whole motion of the step, checked in the room's frame
        low = min(
            certify(robot, room, pose.compose(se3_exp(info["filtered_action"], 0.1 * k / 50))).margin for k in range(51)
        )
        w, v = np.linalg.norm(info["filtered_action"][:3]), np.linalg.norm(info["filtered_action"][3:])
        assert low >= -w * (w * robot.radius + v) * (0.1 / 50) ** 2 / 8 - 1e-12


def test_3d_env_protocol_errors():
    env = _Box3DEnv(ROBOTS["box"])
    env.action_space = spaces.Box(-np.ones(3), np.ones(3), dtype=np.float64)
    with pytest.raises(ConfigError, match="Box\\(6\\)"):
        SafetyFilter(env)
    env = _Box3DEnv(ROBOTS["box"])
    with pytest.raises(ConfigError, match="3D"):
        SafetyFilter(env, config=ControllerConfig())
    with pytest.raises(ConfigError, match="exceed"):
        SafetyFilter(env, config=config_for_env(env, v_max=0.8))
