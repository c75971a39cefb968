"""The paper's controller as an agent: track the environment's local reference inside its free region."""

from __future__ import annotations

import numpy as np

from sos_safety import ControllerConfig, SafeTwistController, Shape, Solution


def tracker_config(env, **overrides) -> ControllerConfig:
    """A :class:`~sos_safety.ControllerConfig` matched to a sos-nav environment.

    The screw step is one control period (``dt = env.control_dt``), the limits are the env's
    action limits, and the whole motion over the step is certified (``certify_sweep=True``), not
    only its end pose. ``Q_p = diag(5, 2)`` as in the paper; ``Q_R = I`` rather than the paper's
    0.1 I: with the lighter heading weight the rectangle reaches a narrow corner nose-first and
    wedges (the L-turn), and it aligns late with gaps in the forest (measured: 8 stalls and
    1,277 replans against none and 163 on forest seed 0). Any field can be overridden.
    """
    u = env.unwrapped
    settings = {
        "dt": u.control_dt,
        "v_max": u.v_max,
        "omega_max": u.omega_max,
        "Q_p": np.diag([5.0, 2.0]),
        "Q_R": np.eye(4),
        "certify_sweep": True,
    }
    settings.update(overrides)
    return ControllerConfig(**settings)


class SOSTrackerAgent:
    """Chooses the certified twist that tracks ``info["reference"]`` inside ``info["free_region"]``.

    ``predict(obs, info)`` returns the action and the controller's :class:`~sos_safety.Solution`
    (so scripts can log ``solve_time``, ``status`` and ``certified``); ``obs`` is unused, the
    agent reads the environment's interface keys from ``info``.
    """

    def __init__(self, robot: Shape, config: ControllerConfig | None = None):
        self.controller = SafeTwistController(robot, config)

    @classmethod
    def for_env(cls, env, **overrides) -> SOSTrackerAgent:
        return cls(env.unwrapped.robot, tracker_config(env, **overrides))

    def predict(self, obs, info: dict) -> tuple[np.ndarray, Solution]:
        sol = self.controller.solve(info["reference"], info["free_region"])
        return sol.twist.astype(np.float32), sol
