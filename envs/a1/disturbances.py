"""Physical disturbances of the A1: trunk payload, ground friction and random pushes.

These are the legged faults of ``SOSNav/IndoorA1-v0`` (:class:`envs.faults.Faults` ``payload``,
``friction``, ``push`` and ``push_interval``). None of them is announced to the controller: the
:class:`~envs.a1.TwistTrackingController` keeps the URDF mass model and copes through feedback.

* :func:`apply_payload`: ``kg`` added to the trunk (base link), spread like the trunk's own mass:
  the centre of mass stays where it is and the principal moments of inertia scale with the mass
  (a load of the trunk's size strapped around it).
* :func:`set_ground_friction`: the foot-floor friction coefficient. Bullet combines the friction
  of two touching bodies by **multiplying** their lateral friction coefficients
  (``btManifoldResult::calculateCombinedFriction``: ``mu = mu_0 * mu_1``, clamped to [-10, 10]),
  so the floor's coefficient is set to ``mu / mu_foot`` with ``mu_foot`` the toes' own
  coefficient (1.0 for :class:`~envs.a1.A1Robot` by default), which gives exactly ``mu`` at the feet.
* :class:`PushSchedule`: horizontal impulses on the trunk at exponential random intervals, each
  delivered as a force ``impulse / dt`` held for exactly one physics step of length ``dt``
  (PyBullet clears external forces after every ``stepSimulation``, so the force acts on that
  step only and carries the whole impulse).
"""

from __future__ import annotations

import math

import numpy as np
import pybullet as p


def apply_payload(client: int, body: int, kg: float) -> float:
    """Add ``kg`` to the trunk (base link) of ``body``; returns the trunk's new mass, kg.

    The payload is spread like the trunk's own mass: its centre of mass is unchanged and the
    principal moments of inertia (in the trunk's inertial frame) are scaled by
    ``(m + kg) / m``. Both are set explicitly: ``p.changeDynamics(mass=...)`` alone would
    recompute the inertia from the collision shape. ``kg = 0`` leaves the body untouched."""
    kg = float(kg)
    if not math.isfinite(kg) or kg < 0.0:
        raise ValueError(f"payload must be a finite number of kg >= 0, got {kg!r}")
    info = p.getDynamicsInfo(body, -1, physicsClientId=client)
    mass, inertia = float(info[0]), np.array(info[2], dtype=float)
    if kg == 0.0:
        return mass
    if mass <= 0.0:
        raise ValueError("the base link has no mass (a fixed base?): cannot add a payload")
    new_mass = mass + kg
    p.changeDynamics(body, -1, mass=new_mass, physicsClientId=client)
    p.changeDynamics(body, -1, localInertiaDiagonal=(inertia * (new_mass / mass)).tolist(), physicsClientId=client)
    return new_mass


def set_ground_friction(client: int, floor_id: int, body: int, mu: float, foot_links=None) -> float:
    """Make the foot-floor friction coefficient ``mu``; returns the floor's coefficient set.

    Bullet's contact friction is the product of the two bodies' lateral friction coefficients,
    so the floor gets ``mu / mu_foot``, ``mu_foot`` the toes' coefficient (read from ``body``;
    the links named ``*_toe`` unless ``foot_links`` lists them; they must all share one value).
    The other links touching the floor get ``mu / mu_foot`` times their own coefficient (0.5 for
    the A1's URDF links). Raises ValueError if ``mu`` is not positive or the product exceeds
    Bullet's clamp of 10."""
    mu = float(mu)
    if not math.isfinite(mu) or mu <= 0.0:
        raise ValueError(f"friction must be a finite number > 0, got {mu!r}")
    if foot_links is None:
        foot_links = [
            j
            for j in range(p.getNumJoints(body, physicsClientId=client))
            if p.getJointInfo(body, j, physicsClientId=client)[12].decode().endswith("_toe")
        ]
    if not foot_links:
        raise ValueError("no foot links found (links named *_toe)")
    foot_mu = {float(p.getDynamicsInfo(body, j, physicsClientId=client)[1]) for j in foot_links}
    if len(foot_mu) != 1:
        raise ValueError(f"the feet have different friction coefficients {sorted(foot_mu)}")
    (mu_foot,) = foot_mu
    if mu > 10.0:
        raise ValueError(f"Bullet clamps combined friction to 10, got {mu}")
    floor_mu = mu / mu_foot
    p.changeDynamics(floor_id, -1, lateralFriction=floor_mu, physicsClientId=client)
    return floor_mu


def contact_friction(client: int, body_a: int, link_a: int, body_b: int, link_b: int) -> float:
    """The friction coefficient Bullet uses between two links: the product of their lateral
    friction coefficients (clamped to 10)."""
    mu_a = p.getDynamicsInfo(body_a, link_a, physicsClientId=client)[1]
    mu_b = p.getDynamicsInfo(body_b, link_b, physicsClientId=client)[1]
    return float(min(mu_a * mu_b, 10.0))


class PushSchedule:
    """Horizontal pushes of ``impulse`` N s at exponential random intervals of mean
    ``mean_interval`` s, each in a uniformly random horizontal direction.

    The clock is the caller's (``t``, s since the schedule was reset). :meth:`due` answers, for
    one physics step ``[t, t + dt)``, the world-frame force ``(fx, fy, 0)`` N that delivers the
    pushes falling in that step (``impulse / dt`` each, summed if several do) or ``None``.
    Apply it on the trunk's centre of mass for that one step::

        p.applyExternalForce(body, -1, force, com, p.WORLD_FRAME)

    PyBullet clears external forces after each ``stepSimulation``, so one push acts on one step
    only. Every random draw comes from the generator passed to :meth:`reset` (push times from
    ``rng.exponential``, directions from ``rng.uniform``), so a seeded episode replays exactly;
    with ``impulse == 0`` nothing is ever drawn.

    Attributes:
        count: pushes delivered since :meth:`reset`; ``next_time``: the next push's time, s.
        last: ``(time, force)`` of the latest push, or ``None``.
    """

    def __init__(self, impulse: float, mean_interval: float = 2.0) -> None:
        impulse, mean_interval = float(impulse), float(mean_interval)
        if not math.isfinite(impulse) or impulse < 0.0:
            raise ValueError(f"impulse must be finite and >= 0 N s, got {impulse!r}")
        if not math.isfinite(mean_interval) or mean_interval <= 0.0:
            raise ValueError(f"mean_interval must be finite and > 0 s, got {mean_interval!r}")
        self.impulse = impulse
        self.mean_interval = mean_interval
        self._rng: np.random.Generator | None = None
        self.count = 0
        self.next_time = math.inf
        self.last: tuple[float, np.ndarray] | None = None

    @property
    def active(self) -> bool:
        return self.impulse > 0.0

    def reset(self, rng: np.random.Generator) -> None:
        """Restart the clock at 0 and draw the first push time from ``rng``."""
        self._rng = rng
        self.count = 0
        self.last = None
        self.next_time = float(rng.exponential(self.mean_interval)) if self.active else math.inf

    def due(self, t: float, dt: float) -> np.ndarray | None:
        """The force (3,) to hold during the physics step ``[t, t + dt)`` so that it carries the
        pushes that fall in it (each ``impulse`` N s), or ``None`` if none does."""
        if self._rng is None:
            raise RuntimeError("PushSchedule.due before reset(rng)")
        if not dt > 0.0:
            raise ValueError(f"dt must be > 0, got {dt!r}")
        if t + dt <= self.next_time:
            return None
        force = np.zeros(3)
        while self.next_time < t + dt:
            angle = float(self._rng.uniform(0.0, 2.0 * math.pi))
            push = np.array([math.cos(angle), math.sin(angle), 0.0]) * (self.impulse / dt)
            force += push
            self.count += 1
            self.last = (self.next_time, push)
            self.next_time += float(self._rng.exponential(self.mean_interval))
        return force
