"""stable-baselines3 agents on the sos-nav forest, trained with and without the safety filter.

Needs the ``rl`` extra (``pip install sos-nav[rl]``: stable-baselines3 and torch).

* :mod:`agents.rl.config`: the forest task and the PPO / SAC hyperparameters (dataclasses);
* :mod:`agents.rl.env`: the env stack (filter, action rescaling, compact observation);
* :mod:`agents.rl.callbacks`: safety statistics for the SB3 logger, progress, wall-clock budget;
* :mod:`agents.rl.training`: :func:`train`, :func:`save_run`, :func:`load_run`, :func:`evaluate`.
"""

from .config import ForestTask, PPOConfig, SACConfig, algo_config
from .env import CompactObservation, make_task_env
from .training import EvaluationSummary, TrainingRun, evaluate, load_run, make_training_env, save_run, train

__all__ = [
    "CompactObservation",
    "EvaluationSummary",
    "ForestTask",
    "PPOConfig",
    "SACConfig",
    "TrainingRun",
    "algo_config",
    "evaluate",
    "load_run",
    "make_task_env",
    "make_training_env",
    "save_run",
    "train",
]
