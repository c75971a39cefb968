"""The Unitree A1 of ``pybullet_data`` (``a1/a1.urdf``) as a torque-controlled PyBullet body.

:class:`A1Robot` loads the URDF into a given PyBullet client, finds the 12 actuated joints and the
4 toe links by name, reads the torque limits from the URDF joint effort limits, configures the
contact and joint dynamics, releases PyBullet's default velocity motors and exposes a batched state
readout (:class:`A1State`) and :meth:`A1Robot.apply_torques`.

Deliberate dynamics settings (all documented on :class:`A1Robot`):

* ``joint_damping`` (default 0.01 N m s/rad): a small viscous friction in every actuated joint, of
  the order of a geared motor's; the URDF says 0. It only damps chatter and is not used as a
  control term.
* ``foot_friction`` (default 1.0): lateral friction of the toe spheres. Bullet combines two bodies'
  friction coefficients by multiplication, so on the default ``plane.urdf`` (friction 1.0) the
  foot-ground coefficient equals this value. The stance force QP uses a much smaller ``mu`` (0.4),
  20 % below the slipperiest ground of the friction fault (0.5, :mod:`envs.a1.disturbances`).
* Link linear/angular damping is set to 0: Bullet's default (0.04) is a fictitious air drag that
  would quietly help the controller.

The only calls that act on the base are in :meth:`A1Robot.reset` (placing the robot); after that
the robot is moved exclusively through joint torques.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import pybullet as p
import pybullet_data

from .kinematics import L_HIP, LEG_NAMES, SIDE_SIGN, TOE_RADIUS, foot_positions_trunk, inverse_kinematics

logger = logging.getLogger(__name__)

JOINT_SUFFIXES: tuple[str, ...] = ("hip_joint", "upper_joint", "lower_joint")
#: Joint angles (per leg: abduction, thigh, knee) of the crouched posture the robot is reset to.
CROUCH_ANGLES = np.array([0.0, 1.15, -2.65])


def quat_to_matrix(quat) -> np.ndarray:
    """Rotation matrix of a PyBullet quaternion ``(x, y, z, w)``."""
    x, y, z, w = quat
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_rpy(R: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw (``R = Rz(yaw) Ry(pitch) Rx(roll)``, PyBullet's convention)."""
    pitch = np.arcsin(min(max(-R[2, 0], -1.0), 1.0))
    return np.array([np.arctan2(R[2, 1], R[2, 2]), pitch, np.arctan2(R[1, 0], R[0, 0])])


@dataclass(frozen=True)
class A1State:
    """One readout of the robot. World frame is z up; "body" is the trunk link frame.

    ``position`` is the trunk's centre of mass (PyBullet's base position), ``origin`` the trunk
    link (URDF) origin, to which the leg kinematics refer. PyBullet returns base velocities in the
    WORLD frame (``velocity_world``, ``omega_world``); ``velocity_body``/``omega_body`` are those
    rotated into the trunk frame and ``velocity_yaw`` is the linear velocity in the heading (yaw)
    frame: world velocity rotated by ``-yaw``, the frame the twist commands refer to.
    """

    position: np.ndarray
    origin: np.ndarray
    quaternion: np.ndarray
    R: np.ndarray
    rpy: np.ndarray
    velocity_world: np.ndarray
    omega_world: np.ndarray
    velocity_body: np.ndarray
    omega_body: np.ndarray
    velocity_yaw: np.ndarray
    q: np.ndarray  #: (12,) joint angles, legs FR, FL, RR, RL, each (abduction, thigh, knee)
    dq: np.ndarray  #: (12,) joint rates

    @property
    def planar_pose(self) -> tuple[float, float, float]:
        """``(x, y, yaw)``: the trunk link origin on the floor and the heading, the planar pose
        at which ``SOSNav/IndoorA1-v0`` places the footprint (x forward, y left)."""
        return float(self.origin[0]), float(self.origin[1]), float(self.rpy[2])


class A1Robot:
    """The A1 in a PyBullet client, torque controlled.

    Args:
        client: PyBullet physics client id (from ``p.connect``).
        joint_damping: viscous joint friction, N m s/rad, set on all 12 actuated joints.
        foot_friction: lateral friction coefficient of the toe links.
        urdf: path of the URDF relative to ``pybullet_data.getDataPath()``.

    Attributes:
        body: PyBullet body id; ``joint_ids`` (12) and ``toe_link_ids`` (4) PyBullet indices.
        torque_limits: (12,) effort limits read from the URDF, N m.
        joint_lower, joint_upper: (12,) joint limits, rad.
        mass: total mass, kg; ``trunk_mass``; ``com_offset``: trunk COM in the trunk link frame.
        inertia_body: 3x3 composite inertia of the whole robot about its centre of mass in the
            trunk frame, computed in the nominal standing posture (single-rigid-body model).
    """

    def __init__(
        self,
        client: int,
        *,
        joint_damping: float = 0.01,
        foot_friction: float = 1.0,
        urdf: str = "a1/a1.urdf",
    ) -> None:
        if not np.isfinite(joint_damping) or joint_damping < 0:
            raise ValueError(f"joint_damping must be finite and >= 0, got {joint_damping}")
        if not np.isfinite(foot_friction) or foot_friction <= 0:
            raise ValueError(f"foot_friction must be finite and > 0, got {foot_friction}")
        self.client = int(client)
        self.joint_damping = float(joint_damping)
        self.foot_friction = float(foot_friction)
        path = f"{pybullet_data.getDataPath()}/{urdf}"
        self.body = p.loadURDF(path, [0, 0, 0.32], useFixedBase=False, physicsClientId=self.client)
        names = {}
        infos = {}
        for j in range(p.getNumJoints(self.body, physicsClientId=self.client)):
            info = p.getJointInfo(self.body, j, physicsClientId=self.client)
            names[info[1].decode()] = j
            infos[j] = info
            names["link:" + info[12].decode()] = j
        try:
            self.joint_ids = [names[f"{leg}_{suffix}"] for leg in LEG_NAMES for suffix in JOINT_SUFFIXES]
            self.toe_link_ids = [names[f"link:{leg}_toe"] for leg in LEG_NAMES]
        except KeyError as exc:
            raise RuntimeError(f"URDF {path} lacks the expected A1 joint/link {exc}") from exc
        self.torque_limits = np.array([infos[j][10] for j in self.joint_ids])
        self.joint_lower = np.array([infos[j][8] for j in self.joint_ids])
        self.joint_upper = np.array([infos[j][9] for j in self.joint_ids])
        if not np.all(self.torque_limits > 0):
            raise RuntimeError(f"URDF effort limits must be positive, got {self.torque_limits}")

        base_info = p.getDynamicsInfo(self.body, -1, physicsClientId=self.client)
        self.trunk_mass = float(base_info[0])
        self.com_offset = np.array(base_info[3])
        n_links = p.getNumJoints(self.body, physicsClientId=self.client)
        self.mass = self.trunk_mass + sum(
            p.getDynamicsInfo(self.body, j, physicsClientId=self.client)[0] for j in range(n_links)
        )
        for link in range(-1, n_links):
            p.changeDynamics(self.body, link, linearDamping=0.0, angularDamping=0.0, physicsClientId=self.client)
        for j in self.joint_ids:
            p.changeDynamics(self.body, j, jointDamping=self.joint_damping, physicsClientId=self.client)
        for link in self.toe_link_ids:
            p.changeDynamics(self.body, link, lateralFriction=self.foot_friction, physicsClientId=self.client)
        self._release_motors()
        self.inertia_body = self._composite_inertia(n_links)
        self.reset()
        logger.debug("A1 loaded: mass %.3f kg, torque limits %s", self.mass, self.torque_limits[:3])

    # ------------------------------------------------------------------ setup
    def _release_motors(self) -> None:
        """Disable PyBullet's default velocity motors so that TORQUE_CONTROL acts alone."""
        p.setJointMotorControlArray(
            self.body,
            self.joint_ids,
            p.VELOCITY_CONTROL,
            forces=[0.0] * len(self.joint_ids),
            physicsClientId=self.client,
        )

    def standing_joint_angles(self, height: float = 0.26) -> np.ndarray:
        """Joint angles (12,) with every toe centre under its thigh joint, trunk ``height`` above the
        ground (toe sphere touching it)."""
        target = np.zeros((4, 3))
        target[:, 1] = SIDE_SIGN * L_HIP
        target[:, 2] = -(height - TOE_RADIUS)
        return inverse_kinematics(target).reshape(12)

    def _composite_inertia(self, n_links: int) -> np.ndarray:
        """Whole-body inertia about the total COM (trunk axes) in the standing posture."""
        p.resetBasePositionAndOrientation(self.body, [0, 0, 1.0], [0, 0, 0, 1], physicsClientId=self.client)
        for j, angle in zip(self.joint_ids, self.standing_joint_angles(), strict=True):
            p.resetJointState(self.body, j, angle, 0.0, physicsClientId=self.client)
        masses, positions, inertias = [], [], []
        pos, orn = p.getBasePositionAndOrientation(self.body, physicsClientId=self.client)
        info = p.getDynamicsInfo(self.body, -1, physicsClientId=self.client)
        masses.append(info[0])
        positions.append(np.array(pos))
        R = quat_to_matrix(orn) @ quat_to_matrix(info[4])
        inertias.append(R @ np.diag(info[2]) @ R.T)
        states = p.getLinkStates(self.body, list(range(n_links)), physicsClientId=self.client)
        for j, st in enumerate(states):
            info = p.getDynamicsInfo(self.body, j, physicsClientId=self.client)
            masses.append(info[0])
            positions.append(np.array(st[0]))
            R = quat_to_matrix(st[1])  # link world frame is the inertial frame in getLinkState
            inertias.append(R @ np.diag(info[2]) @ R.T)
        masses = np.array(masses)
        positions = np.array(positions)
        com = masses @ positions / masses.sum()
        inertia = np.zeros((3, 3))
        for m, r, inertia_link in zip(masses, positions - com, inertias, strict=True):
            inertia += inertia_link + m * (r @ r * np.eye(3) - np.outer(r, r))
        return inertia

    # ------------------------------------------------------------------ reset
    def reset(self, position=(0.0, 0.0), yaw: float = 0.0, joint_angles: np.ndarray | None = None) -> None:
        """Place the robot at rest, crouched (or at ``joint_angles``), toes touching the ground
        (z = 0), trunk level with heading ``yaw``. This is the only method that moves the base
        directly; it also re-releases the velocity motors."""
        q = np.tile(CROUCH_ANGLES, 4) if joint_angles is None else np.asarray(joint_angles, dtype=float)
        if q.shape != (12,) or not np.all(np.isfinite(q)):
            raise ValueError(f"joint_angles must be 12 finite angles, got shape {q.shape}")
        position = np.asarray(position, dtype=float)
        if position.shape != (2,) or not np.all(np.isfinite(position)) or not np.isfinite(yaw):
            raise ValueError("reset position must be 2 finite numbers and yaw finite")
        toe_z = foot_positions_trunk(q)[:, 2]
        origin_z = -toe_z.min() + TOE_RADIUS + 1e-3
        origin = np.array([position[0], position[1], origin_z])
        quat = p.getQuaternionFromEuler([0.0, 0.0, float(yaw)])
        com = origin + quat_to_matrix(quat) @ self.com_offset
        p.resetBasePositionAndOrientation(self.body, com.tolist(), quat, physicsClientId=self.client)
        p.resetBaseVelocity(self.body, [0, 0, 0], [0, 0, 0], physicsClientId=self.client)
        for j, angle in zip(self.joint_ids, q, strict=True):
            p.resetJointState(self.body, j, float(angle), 0.0, physicsClientId=self.client)
        self._release_motors()

    # ------------------------------------------------------------------ I/O
    def read_state(self) -> A1State:
        """Batched readout of base pose/velocity and joint angles/rates."""
        cid = self.client
        pos, quat = p.getBasePositionAndOrientation(self.body, physicsClientId=cid)
        v, w = p.getBaseVelocity(self.body, physicsClientId=cid)
        joints = p.getJointStates(self.body, self.joint_ids, physicsClientId=cid)
        q = np.array([s[0] for s in joints])
        dq = np.array([s[1] for s in joints])
        R = quat_to_matrix(quat)
        position = np.array(pos)
        v = np.array(v)
        w = np.array(w)
        rpy = matrix_to_rpy(R)
        cy, sy = np.cos(rpy[2]), np.sin(rpy[2])
        velocity_yaw = np.array([cy * v[0] + sy * v[1], -sy * v[0] + cy * v[1], v[2]])
        return A1State(
            position=position,
            origin=position - R @ self.com_offset,
            quaternion=np.array(quat),
            R=R,
            rpy=rpy,
            velocity_world=v,
            omega_world=w,
            velocity_body=R.T @ v,
            omega_body=R.T @ w,
            velocity_yaw=velocity_yaw,
            q=q,
            dq=dq,
        )

    def apply_torques(self, tau: np.ndarray) -> np.ndarray:
        """Send joint torques (12,) for the next physics step, clipped to the URDF effort limits.
        Returns the torques actually applied. Raises ValueError on a wrong shape or non-finite value."""
        tau = np.asarray(tau, dtype=float)
        if tau.shape != (12,):
            raise ValueError(f"torques must have shape (12,), got {tau.shape}")
        if not np.all(np.isfinite(tau)):
            raise ValueError(f"torques must be finite, got {tau}")
        tau = np.minimum(np.maximum(tau, -self.torque_limits), self.torque_limits)
        p.setJointMotorControlArray(
            self.body, self.joint_ids, p.TORQUE_CONTROL, forces=tau.tolist(), physicsClientId=self.client
        )
        return tau
