"""What a command really does: late (the commands in flight run first) and off by a bounded error.

A robot with command latency ``L`` executes, after a command is given at ``t``, first the
commands still in flight over ``[t, t + L]`` and then the new one over ``[t + L, t + L + T]``
(``T`` the certified horizon). With a relative twist error ``e`` (each component of every
executed twist within a factor ``[1 - e, 1 + e]`` of the commanded one) the motion is a set
around the commanded one. This module turns both into what the certificate needs:

* the **predicted start** ``P``: the pose reached after the commands in flight, as commanded;
  the region and the reference are moved into its frame, where the new command is certified;
* the **deviation bound** ``delta``: no point of the robot ends up farther than ``delta(tau)``
  from where the commanded motion puts it at time ``tau`` of ``[t, t + L + T]``. The predicted
  start must lie ``delta(t + L)`` inside the region (the deviation of what is in flight), and the
  new motion ``delta(t + L + T)`` inside it (:meth:`ExecutionModel.motion_margin`, the
  controller's ``margin``), so that every motion the error allows stays in the region. Without
  latency the start is where the robot is: it may sit on a face.

The bound. Let two piecewise-constant twists ``V`` (commanded) and ``V'`` (executed) differ by
``|v' - v| <= e |v|`` and ``|w' - w| <= e |w|``. A body point ``x`` (``|x| <= r``) moves at
``R(theta)(v + w J x)``; the difference of the two world velocities is at most
``|v' - v| + |w' - w| r + |theta' - theta| (|v| + |w| r)``, and ``|theta' - theta| <= e Theta``
with ``Theta = integral |w|``. Integrating, the distance between the two positions of ``x`` is at
most ``e S (1 + Theta)`` with ``S = integral (|v| + |w| r)``: the commanded motion's path length
bound. The new command's share is bounded with the largest twist the controller may choose.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .exceptions import ConfigError, GeometryError
from .geometry import Polytope, Pose2D
from .kinematics import se2_exp

#: A region far from the robot: certifying in it gives the zero twist and ``"unsafe_start"``
#: (used where the deviation bound leaves nothing to certify in).
NOWHERE = Polytope(np.vstack([np.eye(2), -np.eye(2)]), np.array([1e3 + 1e-3, 1e-3, 1e-3 - 1e3, 1e-3]))

#: A piece of commanded motion: a body twist ``(v_x, v_y, omega_z)`` and how long it is held, s.
Piece = tuple[np.ndarray, float]


@dataclass(frozen=True)
class ExecutionModel:
    """The declared execution faults of a robot (see the module docs).

    Attributes:
        command_latency: seconds from a command to the moment it takes effect.
        twist_error: relative bound ``e`` in ``[0, 1)`` on each executed twist component.
        body_radius: the largest distance of any point of the robot from its body origin, m.
    """

    command_latency: float = 0.0
    twist_error: float = 0.0
    body_radius: float = 0.0

    def __post_init__(self) -> None:
        for name in ("command_latency", "twist_error", "body_radius"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
                raise ConfigError(f"ExecutionModel.{name} must be a finite number >= 0, got {v!r}")
        if self.twist_error >= 1.0:
            raise ConfigError(f"ExecutionModel.twist_error must be below 1, got {self.twist_error!r}")

    @property
    def trivial(self) -> bool:
        """Commands run at once and exactly: nothing to compensate."""
        return self.command_latency == 0.0 and self.twist_error == 0.0

    @staticmethod
    def predicted_start(in_flight: Sequence[Piece]) -> Pose2D:
        """The pose (in the current body frame) reached after the commands in flight."""
        pose = Pose2D(0.0, 0.0, 0.0)
        for twist, duration in in_flight:
            pose = pose.compose(se2_exp(np.asarray(twist, dtype=float), float(duration)))
        return pose

    def deviation(self, in_flight: Sequence[Piece], horizon: float, v_bound: float, omega_bound: float) -> float:
        """``delta``: how far any point of the robot may be from its commanded motion over the
        commands in flight and then ``horizon`` seconds of a new command with ``|v| <= v_bound``,
        ``|omega| <= omega_bound``."""
        e = self.twist_error
        if e == 0.0:
            return 0.0
        r = self.body_radius
        S = horizon * (v_bound + omega_bound * r)
        Theta = horizon * omega_bound
        for twist, duration in in_flight:
            v, w = math.hypot(float(twist[0]), float(twist[1])), abs(float(twist[2]))
            S += duration * (v + w * r)
            Theta += duration * w
        return e * S * (1.0 + Theta)

    def motion_margin(self, horizon: float, v_bound: float, omega_bound: float) -> float:
        """The clearance every certified motion keeps from the region's faces: the deviation
        bound over the whole ``command_latency + horizon`` at the largest speeds (it bounds
        :meth:`deviation` of whatever is in flight plus the new command)."""
        return self.deviation((), self.command_latency + horizon, v_bound, omega_bound)

    def certification_frame(self, region: Polytope, in_flight: Sequence[Piece]) -> tuple[Polytope, Pose2D]:
        """``(region', P)``: ``region`` in the frame of the predicted start ``P`` (after the
        commands in flight), shrunk by their deviation bound so that the true start is inside
        wherever ``P`` is (:data:`NOWHERE` when nothing is left: only stopping is safe). The
        motion from ``P`` keeps :meth:`motion_margin` from the faces (``ControllerConfig.margin``)."""
        if not in_flight:
            return region, Pose2D(0.0, 0.0, 0.0)
        start = self.predicted_start(in_flight)
        moved = region.transform(start)
        delta = self.deviation(in_flight, 0.0, 0.0, 0.0)
        if delta == 0.0:
            return moved, start
        try:
            return moved.shrink(delta), start
        except GeometryError:  # thinner than 2 delta everywhere: nothing to certify in
            return NOWHERE, start
