"""A headless (or GUI) PyBullet world with a ground plane, the A1 and its controller."""

from __future__ import annotations

import pybullet as p
import pybullet_data

from .controller import TwistTrackingController
from .robot import A1Robot


class A1Simulation:
    """Connects a PyBullet client, sets gravity and the time step, loads ``plane.urdf`` and the A1,
    and builds a :class:`TwistTrackingController`.

    Args:
        time_step: physics step, s (``<= 1/500``).
        gui: open the PyBullet GUI instead of DIRECT.
        robot_kwargs, controller_kwargs: forwarded to :class:`A1Robot` / the controller.
    """

    def __init__(
        self,
        time_step: float = 1.0 / 500.0,
        gui: bool = False,
        robot_kwargs: dict | None = None,
        controller_kwargs: dict | None = None,
    ) -> None:
        if not (0 < time_step <= 1.0 / 500.0 + 1e-12):
            raise ValueError(f"time_step must be in (0, 1/500] s, got {time_step}")
        self.time_step = float(time_step)
        self.client = p.connect(p.GUI if gui else p.DIRECT)
        p.setGravity(0, 0, -9.81, physicsClientId=self.client)
        p.setPhysicsEngineParameter(fixedTimeStep=self.time_step, physicsClientId=self.client)
        self.plane = p.loadURDF(f"{pybullet_data.getDataPath()}/plane.urdf", physicsClientId=self.client)
        self.robot = A1Robot(self.client, **(robot_kwargs or {}))
        self.controller = TwistTrackingController(self.robot, dt=self.time_step, **(controller_kwargs or {}))
        self.time = 0.0

    def reset(self, position=(0.0, 0.0), yaw: float = 0.0) -> None:
        """Place the robot crouched at ``position``/``yaw`` and restart the controller (stand-up)."""
        self.robot.reset(position=position, yaw=yaw)
        self.controller.reset()
        self.time = 0.0

    def step(self) -> None:
        """One controller step and one physics step."""
        self.controller.step()
        p.stepSimulation(physicsClientId=self.client)
        self.time += self.time_step

    def close(self) -> None:
        if p.isConnected(self.client):
            p.disconnect(self.client)

    def __enter__(self) -> A1Simulation:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
