"""Unitree A1 (URDF of ``pybullet_data``) in PyBullet: robot, analytic leg kinematics, trot
schedule, Raibert swing legs, ground-reaction-force QP and :class:`TwistTrackingController`.

Quick start::

    from envs.a1 import A1Simulation
    with A1Simulation() as sim:
        sim.controller.set_command(0.3, 0.0, 0.0)
        for _ in range(2000):
            sim.step()
"""

from .controller import COMMAND_LIMITS, ControllerGains, TwistTrackingController
from .gait import GaitMode, GaitState, TrotScheduler
from .robot import A1Robot, A1State
from .sim import A1Simulation
from .stance import StanceForceQP, desired_wrench, wrench_matrix
from .swing import SwingLegController

__all__ = [
    "COMMAND_LIMITS",
    "A1Robot",
    "A1Simulation",
    "A1State",
    "ControllerGains",
    "GaitMode",
    "GaitState",
    "StanceForceQP",
    "SwingLegController",
    "TrotScheduler",
    "TwistTrackingController",
    "desired_wrench",
    "wrench_matrix",
]
