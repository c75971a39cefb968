"""The paper's controller as an agent: track the environment's local reference inside its free region."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from sos_safety import ControllerConfig, SafeTwistController, Shape, Solution
from sos_safety.execution import ExecutionModel
from sos_safety.wrappers import config_for_env, execution_model_for_env


def tracker_config(env, **overrides) -> ControllerConfig:
    """A :class:`~sos_safety.ControllerConfig` matched to a sos-nav environment.

    The same settings as the safety filter's (:func:`sos_safety.wrappers.config_for_env`): the
    screw step is one control period (``dt = env.control_dt``), the limits are the env's action
    limits, and the whole motion over the step is certified (``certify_sweep=True``), not only
    its end pose. ``Q_p = diag(5, 2)`` as in the paper; ``Q_R = I`` rather than the paper's
    0.1 I: with the lighter heading weight the rectangle reaches a narrow corner nose-first and
    wedges (the L-turn), and it aligns late with gaps in the forest (measured: 8 stalls and
    1,277 replans against none and 163 on forest seed 0). Any field can be overridden.
    """
    return config_for_env(env, **overrides)


class SOSTrackerAgent:
    """Chooses the certified twist that tracks ``info["reference"]`` inside ``info["free_region"]``.

    ``predict(obs, info)`` returns the action (float64, exactly the certified twist: rounding to
    the action space's float32 could push a command on a face of the certified set ~1e-8
    outside it) and the controller's :class:`~sos_safety.Solution`
    (so scripts can log ``solve_time``, ``status`` and ``certified``); ``obs`` is unused, the
    agent reads the environment's interface keys from ``info``.

    With ``config.margin > 0`` (an env's ``command_margin``: room for a walking robot's sway) the
    margin is a preference: when no moving command keeps it, the plain certified problem
    (``margin = 0``) is solved instead, so that the robot is never held still by the margin
    alone. Either way the command is certified.
    """

    def __init__(self, robot: Shape, config: ControllerConfig | None = None, execution: ExecutionModel | None = None):
        self.controller = SafeTwistController(robot, config)
        cfg = self.controller.config
        self.execution = ExecutionModel(body_radius=float(robot.radius)) if execution is None else execution
        # The margin the twist error needs is never dropped; a sway margin on top of it may be.
        keep = min(self.execution.motion_margin(cfg.dt, cfg.v_max * math.sqrt(2.0), cfg.omega_max), cfg.margin)
        self._without_margin = SafeTwistController(robot, replace(cfg, margin=keep)) if cfg.margin > keep else None

    @classmethod
    def for_env(cls, env, **overrides) -> SOSTrackerAgent:
        """The agent for a sos-nav env: its shape, :func:`tracker_config` and the env's declared
        command latency and twist error (:func:`sos_safety.wrappers.execution_model_for_env`)."""
        return cls(env.unwrapped.robot, tracker_config(env, **overrides), execution_model_for_env(env))

    def predict(self, obs, info: dict) -> tuple[np.ndarray, Solution]:
        reference, region = info["reference"], info["free_region"]
        if not self.execution.trivial:
            # With latency the command starts where the commands in flight leave the robot; with a
            # twist error every motion it allows must stay inside (sos_safety.execution).
            region, start = self.execution.certification_frame(region, info.get("commands_in_flight", ()))
            reference = reference.relative_to(start)
        sol = self.controller.solve(reference, region)
        if not sol.found and self._without_margin is not None:
            plain = self._without_margin.solve(reference, region)
            if plain.found:
                plain.extras["margin_dropped"] = True
                return plain.twist, plain
        return sol.twist, sol
