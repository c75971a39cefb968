"""Run one episode of an agent in a sos-nav environment and score it with :func:`envs.episode_metrics`."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from envs.metrics import EpisodeRecorder, episode_metrics
from sos_safety import Polytope, Shape, certify
from sos_safety.certify import certify_twist

#: Poses along the step at which :func:`command_certified` checks the swept motion.
SWEEP_SUBSTEPS = 4


def command_certified(robot: Shape, region: Polytope, twist: np.ndarray, dt: float) -> bool:
    """The independent geometric check of one executed command, the same for every method.

    ``True`` when holding the body ``twist`` for ``dt`` keeps ``robot`` inside ``region`` (body
    frame at the start of the step) over the whole motion: the start pose and the swept motion
    (:func:`sos_safety.certify.certify_twist` with :data:`SWEEP_SUBSTEPS` poses and the arc
    bound between them). The zero twist does not move the robot, so it never leaves the region.
    Shares no code with any controller's own claim.
    """
    twist = np.asarray(twist, dtype=float)
    if not np.any(twist):
        return True
    if not certify(robot, region).contained:
        return False
    return bool(certify_twist(robot, region, twist, dt, SWEEP_SUBSTEPS).contained)


@dataclass
class Episode:
    """A finished run: its metrics, the driven poses ``(T, 3)`` and a few counters.

    ``uncertified_commands`` counts the moving commands that the independent check
    (:func:`command_certified`) finds leaving the step's free region, whatever the agent;
    ``false_claims`` the commands an agent reported as certified that fail it (a bug if ever
    nonzero).
    """

    metrics: dict
    poses: np.ndarray
    statuses: dict = field(default_factory=dict)
    uncertified_commands: int = 0
    steps: int = 0
    false_claims: int = 0


def rollout(env, agent, seed: int | None = None, max_steps: int | None = None) -> Episode:
    """Run ``agent`` (``predict(obs, info) -> (action, solution)``) until the episode ends.

    ``solution`` may be ``None`` for agents without a solver; otherwise its ``solve_time``
    feeds the optimization-time metric and its ``status`` is counted. Every command, as the env
    executes it (clipped to the action box), is checked against that step's
    ``info["free_region"]`` by :func:`command_certified`. An agent that builds its own map
    reports ``solution.map_time`` (the map-processing metric then uses it instead of the env's
    free-region time). ``agent.reset()`` is called first if it exists.
    """
    if hasattr(agent, "reset"):
        agent.reset()
    u = env.unwrapped
    low, high = (np.asarray(b, dtype=float) for b in (u.action_space.low, u.action_space.high))
    obs, info = env.reset(seed=seed)
    record = EpisodeRecorder(u.control_dt)
    record.add(info)
    statuses: dict[str, int] = {}
    uncertified = false_claims = 0
    steps = 0
    while max_steps is None or steps < max_steps:
        action, solution = agent.predict(obs, info)
        executed = np.clip(np.asarray(action, dtype=float), low, high)
        ok = command_certified(u.robot, info["free_region"], executed, u.control_dt)
        uncertified += int(not ok)
        solve_time, map_time = None, "env"
        if solution is not None:
            map_time = getattr(solution, "map_time", "env")
            solve_time = solution.solve_time
            statuses[solution.status] = statuses.get(solution.status, 0) + 1
            false_claims += int(bool(getattr(solution, "certified", False)) and not ok)
        obs, _, terminated, truncated, info = env.step(action)
        steps += 1
        record.add(info, solve_time, map_time)
        if terminated or truncated:
            break
    return Episode(episode_metrics(record), np.asarray(record.poses), statuses, uncertified, steps, false_claims)
