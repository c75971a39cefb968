"""stable-baselines3 callbacks: safety statistics for the logger, a tqdm progress bar, a wall-clock budget."""

from __future__ import annotations

import time
from dataclasses import dataclass

from stable_baselines3.common.callbacks import BaseCallback
from tqdm.auto import tqdm


@dataclass
class EpisodeRecord:
    """One finished training episode, for learning curves."""

    timestep: int
    wall_time: float
    episode_return: float
    length: int
    success: bool
    collisions: int
    filter_interventions: int
    filter_failures: int


class SafetyStatsCallback(BaseCallback):
    """Counts filter interventions, collisions and uncertified commands during training.

    Each rollout it records to the SB3 logger: ``safety/intervention_rate`` (share of steps the
    filter changed the command), ``safety/collisions`` (contact onsets since training began),
    ``safety/uncertified`` (filtered steps whose command failed the check), ``safety/failures``
    (solver failures answered with the zero twist) and ``safety/episodes``. Finished episodes
    are kept in :attr:`episodes` (they need a ``Monitor`` around each env for the return).
    """

    def __init__(self, verbose: int = 0):
        super().__init__(verbose)
        self.episodes: list[EpisodeRecord] = []
        self.collisions = 0
        self.uncertified = 0
        self.failures = 0
        self._steps = 0
        self._active = 0
        self._t0 = time.perf_counter()

    def _on_training_start(self) -> None:
        self._t0 = time.perf_counter()

    def _on_step(self) -> bool:
        for info in self.locals["infos"]:
            self._steps += 1
            self.collisions += int(bool(info.get("collision", False)))
            if "filter_active" in info:
                self._active += int(info["filter_active"])
                self.uncertified += int(not info["certified"])
                self.failures += int(info["filter_status"] == "failed")
            episode = info.get("episode")
            if episode is not None:
                self.episodes.append(
                    EpisodeRecord(
                        timestep=self.num_timesteps,
                        wall_time=time.perf_counter() - self._t0,
                        episode_return=float(episode["r"]),
                        length=int(episode["l"]),
                        success=bool(info.get("is_success", False)),
                        collisions=int(info.get("collisions", 0)),
                        filter_interventions=int(info.get("filter_interventions", 0)),
                        filter_failures=int(info.get("filter_failures", 0)),
                    )
                )
        return True

    def _on_rollout_end(self) -> None:
        self.logger.record("safety/intervention_rate", self._active / max(self._steps, 1))
        self.logger.record("safety/collisions", self.collisions)
        self.logger.record("safety/uncertified", self.uncertified)
        self.logger.record("safety/failures", self.failures)
        self.logger.record("safety/episodes", len(self.episodes))


class ProgressCallback(BaseCallback):
    """A tqdm bar over the timestep budget, showing episodes, recent success and collisions."""

    def __init__(self, total: int, stats: SafetyStatsCallback | None = None, desc: str = "training"):
        super().__init__()
        self.total, self.stats, self.desc = total, stats, desc
        self._bar: tqdm | None = None

    def _on_training_start(self) -> None:
        # disable=None: quiet when stderr is not a terminal (logs, CI); --no-progress drops the callback.
        self._bar = tqdm(total=self.total, desc=self.desc, unit="step", smoothing=0.05, disable=None)

    def _on_step(self) -> bool:
        self._bar.update(self.num_timesteps - self._bar.n)
        if self.stats is not None and self.n_calls % 50 == 0:
            recent = self.stats.episodes[-20:]
            success = sum(e.success for e in recent) / len(recent) if recent else 0.0
            self._bar.set_postfix(
                episodes=len(self.stats.episodes),
                success=f"{success:.0%}",
                collisions=self.stats.collisions,
                refresh=False,
            )
        return True

    def _on_training_end(self) -> None:
        self._bar.close()


class WallClockBudget(BaseCallback):
    """Stops training once ``seconds`` of wall time have passed (checked every step)."""

    def __init__(self, seconds: float):
        super().__init__()
        self.seconds = float(seconds)
        self._t0 = time.perf_counter()
        self.stopped_early = False

    def _on_training_start(self) -> None:
        self._t0 = time.perf_counter()

    def _on_step(self) -> bool:
        if time.perf_counter() - self._t0 >= self.seconds:
            self.stopped_early = True
            return False
        return True
