"""Trot scheduler with a stand-up phase and a standing (all feet in stance) mode.

Modes, in order of occurrence:

* ``STAND_UP``: for ``stand_up_time`` seconds after :meth:`TrotScheduler.reset` all feet are in
  stance while the controller raises the trunk from the crouched reset posture.
* ``STAND``: all four feet in stance (the answer to a zero command).
* ``TROT``: diagonal pairs FR+RL and FL+RR alternate. One cycle lasts
  ``T = stance_time / duty``; leg ``i`` with phase offset ``o_i`` (0 for FR, RL; 0.5 for FL, RR)
  is in stance while ``(phase - o_i) mod 1 < duty``. With ``duty > 0.5`` there are two short
  four-foot stance windows per cycle. A request to stop is honoured at the next instant at which
  all feet are in stance, so no foot is put down early.

Leg order FR, FL, RR, RL as in :mod:`envs.a1.kinematics`.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np

#: Trot phase offsets, order FR, FL, RR, RL: diagonal pairs FR+RL and FL+RR.
TROT_OFFSETS = np.array([0.0, 0.5, 0.5, 0.0])


class GaitMode(Enum):
    STAND_UP = "stand_up"
    STAND = "stand"
    TROT = "trot"


@dataclass(frozen=True)
class GaitState:
    """Schedule at one instant. ``contacts[i]``: leg i scheduled in stance. ``swing_phase[i]`` in
    [0, 1] is the progress through the current swing (0 for stance legs); ``stance_phase[i]`` the
    progress through the current stance (0 for swing legs, also 0 while standing)."""

    mode: GaitMode
    contacts: np.ndarray
    swing_phase: np.ndarray
    stance_phase: np.ndarray
    time_in_mode: float


class TrotScheduler:
    """Time-based trot schedule (see module docstring).

    Args:
        stance_time: seconds per stance, > 0.
        duty: fraction of the cycle a leg is in stance, in (0.5, 1).
        stand_up_time: seconds of the initial stand-up phase, >= 0.
    """

    def __init__(self, stance_time: float = 0.3, duty: float = 0.6, stand_up_time: float = 1.0) -> None:
        if not (np.isfinite(stance_time) and stance_time > 0):
            raise ValueError(f"stance_time must be finite and > 0, got {stance_time}")
        if not (np.isfinite(duty) and 0.5 < duty < 1.0):
            raise ValueError(f"duty must be in (0.5, 1), got {duty}")
        if not (np.isfinite(stand_up_time) and stand_up_time >= 0):
            raise ValueError(f"stand_up_time must be finite and >= 0, got {stand_up_time}")
        self.stance_time = float(stance_time)
        self.duty = float(duty)
        self.period = self.stance_time / self.duty
        self.swing_time = self.period - self.stance_time
        self.stand_up_time = float(stand_up_time)
        self.reset()

    def reset(self) -> None:
        self.mode = GaitMode.STAND_UP if self.stand_up_time > 0 else GaitMode.STAND
        self.phase = 0.0
        self.time_in_mode = 0.0

    def _leg_phases(self) -> np.ndarray:
        return (self.phase - TROT_OFFSETS) % 1.0

    def state(self) -> GaitState:
        if self.mode is not GaitMode.TROT:
            zeros = np.zeros(4)
            return GaitState(self.mode, np.ones(4, dtype=bool), zeros, zeros.copy(), self.time_in_mode)
        local = self._leg_phases()
        contacts = local < self.duty
        stance_phase = np.where(contacts, local / self.duty, 0.0)
        swing_phase = np.where(contacts, 0.0, (local - self.duty) / (1.0 - self.duty))
        return GaitState(self.mode, contacts, swing_phase, stance_phase, self.time_in_mode)

    def update(self, dt: float, walk: bool) -> GaitState:
        """Advance by ``dt`` seconds; ``walk`` requests trotting (True) or standing (False)."""
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be finite and > 0, got {dt}")
        self.time_in_mode += dt
        if self.mode is GaitMode.STAND_UP:
            if self.time_in_mode >= self.stand_up_time:
                self.mode, self.time_in_mode = GaitMode.STAND, 0.0
        elif self.mode is GaitMode.STAND:
            if walk:
                self.mode, self.time_in_mode, self.phase = GaitMode.TROT, 0.0, 0.0
        else:
            self.phase = (self.phase + dt / self.period) % 1.0
            if not walk and np.all(self._leg_phases() < self.duty):
                self.mode, self.time_in_mode = GaitMode.STAND, 0.0
        return self.state()
