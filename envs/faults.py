"""The fault model of the sos-nav environments: what goes wrong on a real robot, one keyword.

``gym.make(id, faults={"beam_dropout": 0.6, "command_latency": 0.06})`` or
``faults=envs.Faults(...)``. Everything is off by default, and every random draw comes from the
env's ``np_random`` (seeded by ``reset(seed=...)``), so a faulty episode replays exactly.

Sensor faults (the lidar scan the robot receives):

* ``beam_dropout``: probability that a beam returns nothing (reported as no return, as drivers do);
* ``scan_blackout``: probability that a whole scan returns nothing (every beam: no return);
* ``spurious_returns``: expected ghost points per scan (Poisson), each a beam returning at a
  uniform range short of its true one (dust, rain, reflections);
* ``range_noise``: standard deviation of Gaussian range noise, m (on top of ``lidar_noise``);
* ``range_bias``: constant range offset, m (positive: the lidar reads too far);
* ``scan_latency``: s; the scan used at step ``t`` was taken at ``t - scan_latency``;
* ``scan_rate``: Hz, at most the control rate; scans arrive less often than commands
  (``None``: one scan per control step).

Actuation and state-estimation faults:

* ``command_latency``: s; each twist is applied that much later (the commands in flight are
  reported as ``info["commands_in_flight"]``);
* ``twist_error``: relative bound ``e``; the executed twist is the commanded one scaled per
  component by a factor drawn uniformly in ``[1 - e, 1 + e]``, redrawn every control step;
* ``odometry_noise``: relative bound ``e``; each control step's measured motion (its body-frame
  ``dx, dy, dyaw``) is the true one scaled per component by a factor drawn uniformly in
  ``[1 - e, 1 + e]``, so the pose the robot believes (``info["odometry_pose"]``) drifts from the
  true one (``info["pose"]``).

Legged robot (``SOSNav/IndoorA1-v0`` only):

* ``push``: N s; horizontal impulses of this magnitude, in a uniformly random direction, on the
  trunk; ``push_interval``: mean seconds between pushes (exponential, 2 s by default);
* ``payload``: kg added to the trunk;
* ``friction``: the ground's lateral friction coefficient (``None``: the URDF plane's).

The stack built from an env reads these declared bounds (:attr:`Faults.perception_bounds`): see
:mod:`envs.obstacle_memory` and :mod:`sos_safety.execution`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

from sos_safety import ConfigError

#: Faults that only a legged robot (its physics) can have.
LEGGED_FAULTS = ("push", "push_interval", "payload", "friction")


def _number(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ConfigError(f"faults[{name!r}] must be a finite number, got {value!r}")
    return float(value)


@dataclasses.dataclass(frozen=True)
class Faults:
    """The faults of one environment (see the module docs for each field's meaning)."""

    beam_dropout: float = 0.0
    scan_blackout: float = 0.0
    spurious_returns: float = 0.0
    range_noise: float = 0.0
    range_bias: float = 0.0
    scan_latency: float = 0.0
    scan_rate: float | None = None
    command_latency: float = 0.0
    twist_error: float = 0.0
    odometry_noise: float = 0.0
    push: float = 0.0
    push_interval: float = 2.0
    payload: float = 0.0
    friction: float | None = None

    def __post_init__(self) -> None:
        for name in ("beam_dropout", "scan_blackout"):
            v = _number(name, getattr(self, name))
            if not 0.0 <= v < 1.0:
                raise ConfigError(f"faults[{name!r}] is a probability in [0, 1), got {v!r}")
        for name in ("twist_error", "odometry_noise"):
            v = _number(name, getattr(self, name))
            if not 0.0 <= v < 1.0:
                raise ConfigError(f"faults[{name!r}] is a relative error bound in [0, 1), got {v!r}")
        for name in ("spurious_returns", "range_noise", "scan_latency", "command_latency", "push", "payload"):
            if _number(name, getattr(self, name)) < 0.0:
                raise ConfigError(f"faults[{name!r}] must be >= 0, got {getattr(self, name)!r}")
        _number("range_bias", self.range_bias)
        if _number("push_interval", self.push_interval) <= 0.0:
            raise ConfigError(f"faults['push_interval'] must be > 0 s, got {self.push_interval!r}")
        for name in ("scan_rate", "friction"):
            value = getattr(self, name)
            if value is not None and _number(name, value) <= 0.0:
                raise ConfigError(f"faults[{name!r}] must be > 0 or None, got {value!r}")

    @classmethod
    def coerce(cls, faults: Faults | Mapping[str, Any] | None) -> Faults:
        """``faults`` as a :class:`Faults`: ``None`` (none), a mapping of field names, or one."""
        if faults is None:
            return cls()
        if isinstance(faults, Faults):
            return faults
        if not isinstance(faults, Mapping):
            raise ConfigError(f"faults must be a dict or an envs.Faults, got {type(faults).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(faults) - known)
        if unknown:
            raise ConfigError(f"unknown fault(s) {unknown}; known: {', '.join(sorted(known))}")
        return cls(**dict(faults))

    def check_for(self, *, control_rate: float, legged: bool) -> None:
        """The faults are possible on this env (:class:`~sos_safety.ConfigError` naming one if not)."""
        if self.scan_rate is not None and self.scan_rate > control_rate + 1e-9:
            raise ConfigError(
                f"faults['scan_rate'] = {self.scan_rate:g} Hz is above the control rate {control_rate:g} Hz; "
                "scans cannot arrive more often than the robot is commanded"
            )
        if not legged:
            used = [n for n in LEGGED_FAULTS if getattr(self, n) != getattr(Faults, n, None)]
            if used:
                raise ConfigError(f"fault(s) {used} apply to a legged robot only (SOSNav/IndoorA1-v0)")

    @property
    def active(self) -> dict[str, Any]:
        """The fields that differ from the defaults (no fault)."""
        default = Faults()
        return {
            f.name: getattr(self, f.name)
            for f in dataclasses.fields(self)
            if getattr(self, f.name) != getattr(default, f.name)
        }

    def scan_period(self, control_dt: float) -> float:
        """Seconds between scans: one per control step unless ``scan_rate`` is lower."""
        return control_dt if self.scan_rate is None else max(1.0 / self.scan_rate, control_dt)
