"""Run one episode of an agent in a sos-nav environment and score it with :func:`envs.episode_metrics`."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from envs.metrics import EpisodeRecorder, episode_metrics
from sos_safety import Polytope, Shape, certify, se2_exp
from sos_safety.certify import certify_twist
from sos_safety.wrappers import execution_model_for_env

#: The independent check's own looseness, m: it certifies poses along the step spaced so that the
#: arc bound between them (:func:`sos_safety.certify.sweep_margin`) is at most this.
CHECK_RESOLUTION = 1e-6
#: A command that leaves the free region by more than this (m) is counted apart: it is not the
#: micrometre arc of a command whose end pose sits on a face.
VISIBLE_EXCURSION = 1e-3
#: With execution faults the motion is checked in this many pieces, each against the deviation
#: bound at its end.
DEVIATION_PIECES = 8


def command_margin(
    robot: Shape,
    region: Polytope,
    twist: np.ndarray,
    dt: float,
    deviation: Callable[[float], float] | None = None,
) -> float:
    """The independent geometric check of one executed command, the same for every method.

    The smallest distance (m) by which ``robot`` stays inside ``region`` (body frame at the start
    of the step) while the body ``twist`` is held for ``dt``: at the start pose and over the
    whole swept motion (:func:`sos_safety.certify.certify_twist` at enough poses that the arc
    bound between them is at most :data:`CHECK_RESOLUTION`). Negative: the motion leaves the
    region by at least that much, up to :data:`CHECK_RESOLUTION`. Shares no code with any
    controller's own claim. The zero twist does not move the robot: its margin is the start's.

    With execution faults (:mod:`sos_safety.execution`) the executed motion may be off the
    commanded one by ``deviation(tau)`` at time ``tau`` of the step (non-decreasing): the start's
    margin is less ``deviation(0)``, and each of :data:`DEVIATION_PIECES` pieces of the motion
    less the deviation at the piece's end.
    """
    twist = np.asarray(twist, dtype=float)
    start = certify(robot, region).margin - (deviation(0.0) if deviation is not None else 0.0)
    if not np.any(twist):
        return float(start)
    wz = abs(float(twist[2]))
    curvature = robot.radius * wz * wz + float(np.hypot(twist[0], twist[1])) * wz
    substeps = 1 if curvature == 0.0 else math.ceil(dt / math.sqrt(2.0 * CHECK_RESOLUTION / curvature))
    if deviation is None:
        return float(min(start, certify_twist(robot, region, twist, dt, max(1, substeps)).margin))
    worst, piece = start, dt / DEVIATION_PIECES
    for k in range(DEVIATION_PIECES):
        moved = region.transform(se2_exp(twist, k * piece)) if k else region
        sweep = certify_twist(robot, moved, twist, piece, max(1, math.ceil(substeps / DEVIATION_PIECES))).margin
        worst = min(worst, sweep - deviation((k + 1) * piece))
    return float(worst)


def command_certified(robot: Shape, region: Polytope, twist: np.ndarray, dt: float) -> bool:
    """:func:`command_margin` ``>= 0``; the zero twist always passes (it cannot leave)."""
    twist = np.asarray(twist, dtype=float)
    return not np.any(twist) or command_margin(robot, region, twist, dt) >= 0.0


@dataclass
class Episode:
    """A finished run: its metrics, the driven poses ``(T, 3)`` and a few counters.

    ``uncertified_commands`` counts the moving commands that the independent check
    (:func:`command_margin`) finds leaving the step's free region, whatever the agent;
    ``visible_excursions`` those that leave it by more than :data:`VISIBLE_EXCURSION`;
    ``deepest_excursion`` is the largest amount by which any command left it (m, 0 if none);
    ``false_claims`` the commands an agent reported as certified that fail it (a bug if ever
    nonzero).
    """

    metrics: dict
    poses: np.ndarray
    statuses: dict = field(default_factory=dict)
    uncertified_commands: int = 0
    steps: int = 0
    false_claims: int = 0
    visible_excursions: int = 0
    deepest_excursion: float = 0.0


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
    execution = execution_model_for_env(env)
    obs, info = env.reset(seed=seed)
    record = EpisodeRecorder(u.control_dt)
    record.add(info)
    statuses: dict[str, int] = {}
    uncertified = false_claims = visible = 0
    deepest = 0.0
    steps = 0
    while max_steps is None or steps < max_steps:
        action, solution = agent.predict(obs, info)
        executed = np.clip(np.asarray(action, dtype=float), low, high)
        if np.any(executed):
            region, deviation = info["free_region"], None
            if not execution.trivial:
                # Judged where the command takes effect (after the commands in flight) and over
                # every motion the twist error allows (sos_safety.execution).
                in_flight = tuple(info.get("commands_in_flight", ()))
                if in_flight:
                    region = region.transform(execution.predicted_start(in_flight))

                def deviation(tau, in_flight=in_flight, executed=executed):
                    return execution.deviation((*in_flight, (executed, tau)), 0.0, 0.0, 0.0)

            margin = command_margin(u.robot, region, executed, u.control_dt, deviation)
            ok = margin >= 0.0
            uncertified += int(not ok)
            visible += int(margin < -VISIBLE_EXCURSION)
            deepest = max(deepest, -margin)
        else:
            ok = True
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
    return Episode(
        episode_metrics(record), np.asarray(record.poses), statuses, uncertified, steps, false_claims, visible, deepest
    )
