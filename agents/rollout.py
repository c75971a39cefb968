"""Run one episode of an agent in a sos-nav environment and score it with :func:`envs.episode_metrics`."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from envs.metrics import EpisodeRecorder, episode_metrics


@dataclass
class Episode:
    """A finished run: its metrics, the driven poses ``(T, 3)`` and a few counters."""

    metrics: dict
    poses: np.ndarray
    statuses: dict = field(default_factory=dict)
    uncertified_commands: int = 0
    steps: int = 0


def rollout(env, agent, seed: int | None = None, max_steps: int | None = None) -> Episode:
    """Run ``agent`` (``predict(obs, info) -> (action, solution)``) until the episode ends.

    ``solution`` may be ``None`` for agents without a solver; otherwise its ``solve_time``
    feeds the optimization-time metric, its ``status`` is counted, and a command the agent did
    not certify (``solution.certified`` False while it moves the robot) is counted too. An agent
    that builds its own map reports ``solution.map_time`` (the map-processing metric then uses
    it instead of the env's free-region time). ``agent.reset()`` is called first if it exists.
    """
    if hasattr(agent, "reset"):
        agent.reset()
    obs, info = env.reset(seed=seed)
    record = EpisodeRecorder(env.unwrapped.control_dt)
    record.add(info)
    statuses: dict[str, int] = {}
    uncertified = 0
    steps = 0
    while max_steps is None or steps < max_steps:
        action, solution = agent.predict(obs, info)
        solve_time, map_time = None, "env"
        if solution is not None:
            map_time = getattr(solution, "map_time", "env")
            solve_time = solution.solve_time
            statuses[solution.status] = statuses.get(solution.status, 0) + 1
            uncertified += int(not solution.certified and np.any(np.asarray(action) != 0))
        obs, _, terminated, truncated, info = env.step(action)
        steps += 1
        record.add(info, solve_time, map_time)
        if terminated or truncated:
            break
    return Episode(episode_metrics(record), np.asarray(record.poses), statuses, uncertified, steps)
