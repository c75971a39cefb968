"""Training settings as plain dataclasses: the task (which forest, which observation) and one
hyperparameter set per algorithm. Saved as JSON next to every model."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any

from sos_safety import ConfigError


@dataclass(frozen=True)
class ForestTask:
    """The forest variant the RL agents train on, sized for a 30-minute budget on 2 CPU cores.

    A 12 m x 4 m ``SOSNav/Forest-v0`` (the paper's is 36 m x 8 m) with 0.15 -> 0.35 trees per
    square metre, driven at 10 Hz (the paper's ``dt = 0.1``) so that an episode is at most
    ``max_episode_steps`` = 400 decisions (40 s; the straight 10 m takes 20 s at 0.5 m/s). The
    goal counts with any heading (``goal_yaw_tolerance = pi``): the policy learns to reach a
    place. A contact ends the episode (``terminate_on_collision``) so that an unfiltered policy
    cannot drive through trunks. A new forest is drawn at every reset.

    The policy sees the 360 lidar ranges min-pooled into ``lidar_sectors`` sectors and scaled
    by the range, the local reference and goal in the body frame, and the last twist
    (:class:`agents.rl.env.CompactObservation`); actions are rescaled to ``[-1, 1]^3``.

    Behind the filter each step's reward is less ``correction_penalty`` times the filter's
    correction ``|filtered - proposed|`` (m/s and rad/s, ``info["filter_correction"]``): the
    filter keeps every command safe whatever the policy proposes, so without this a policy can
    settle on pushing into a trunk that the filter holds it back from, and stall there.
    """

    env_id: str = "SOSNav/Forest-v0"
    length: float = 12.0
    width: float = 4.0
    density: tuple[float, float] = (0.15, 0.35)
    control_rate: float = 10.0
    goal_tolerance: float = 0.3
    goal_yaw_tolerance: float = math.pi
    terminate_on_collision: bool = True
    max_episode_steps: int = 400
    lidar_sectors: int = 36
    robot: str = "rectangle"
    correction_penalty: float = 0.2
    extra_env_kwargs: dict[str, Any] = field(default_factory=dict)

    def env_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of ``gym.make(self.env_id, ...)``."""
        kwargs = {
            "robot": self.robot,
            "length": self.length,
            "width": self.width,
            "density": self.density,
            "control_rate": self.control_rate,
            "goal_tolerance": self.goal_tolerance,
            "goal_yaw_tolerance": self.goal_yaw_tolerance,
            "terminate_on_collision": self.terminate_on_collision,
        }
        kwargs.update(self.extra_env_kwargs)
        return kwargs


@dataclass(frozen=True)
class PPOConfig:
    """stable-baselines3 PPO hyperparameters (defaults: SB3's, with a smaller rollout per env)."""

    learning_rate: float = 3e-4
    n_steps: int = 512
    batch_size: int = 128
    n_epochs: int = 10
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    net_arch: tuple[int, ...] = (128, 128)
    log_std_init: float = -0.5


@dataclass(frozen=True)
class SACConfig:
    """stable-baselines3 SAC hyperparameters (defaults: SB3's, with a smaller buffer and start)."""

    learning_rate: float = 3e-4
    buffer_size: int = 200_000
    learning_starts: int = 2_000
    batch_size: int = 256
    tau: float = 0.005
    gamma: float = 0.99
    train_freq: int = 1
    gradient_steps: int = 1
    ent_coef: str = "auto"
    net_arch: tuple[int, ...] = (128, 128)


ALGO_CONFIGS: dict[str, type] = {"ppo": PPOConfig, "sac": SACConfig}


def algo_config(algo: str, **overrides: Any) -> PPOConfig | SACConfig:
    """The hyperparameters of ``algo`` (``"ppo"`` or ``"sac"``) with ``overrides`` applied."""
    if algo not in ALGO_CONFIGS:
        raise ConfigError(f"algo must be one of {sorted(ALGO_CONFIGS)}, got {algo!r}")
    cls = ALGO_CONFIGS[algo]
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise ConfigError(f"unknown {algo} hyperparameter(s) {unknown}; known: {sorted(known)}")
    return cls(**overrides)


def to_jsonable(obj: Any) -> dict[str, Any]:
    """A dataclass as a JSON-ready dict (tuples become lists)."""
    return asdict(obj)


def task_from_dict(data: dict[str, Any]) -> ForestTask:
    data = dict(data)
    data["density"] = tuple(data["density"])
    return ForestTask(**data)


def algo_from_dict(algo: str, data: dict[str, Any]) -> PPOConfig | SACConfig:
    data = dict(data)
    data["net_arch"] = tuple(data["net_arch"])
    return algo_config(algo, **data)
