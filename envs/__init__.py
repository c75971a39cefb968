"""Gymnasium environments on PyBullet for geometry-aware local navigation.

Importing this package registers:

* ``SOSNav/LTurn-v0``: the paper's L-turn corridor (:class:`envs.LTurnEnv`);
* ``SOSNav/Forest-v0``: the 8 m x 36 m forest (:class:`envs.ForestEnv`);
* ``SOSNav/IndoorA1-v0``: the URDF Unitree A1 walking through a 3 m x 12 m room
  (:class:`envs.IndoorA1Env`);
* ``SOSNav/Map-v0``: a user's occupancy map from a PNG or NumPy grid (:class:`envs.MapEnv`);
* ``SOSNav/Crowd-v0``: a plaza with people walking on their own paths (:class:`envs.CrowdEnv`);
* ``SOSNav/Forest3D-v0``: a free-flying box or ellipsoid through a 3D forest with a 3D lidar
  (:class:`envs.Forest3DEnv`, the SE(3) controller's world).

Every env takes ``faults={...}`` (:class:`envs.Faults`: lost beams and scans, ghosts, noise, late
and sparse scans, command latency, twist and odometry error; pushes, payload and friction for
the A1) and ``movers=N, mover_speed=v`` (people walking through the world).

``gym.make(id, robot="ellipse", control_rate=50, lidar_noise=0.01, ...)`` overrides any
constructor argument. The interface a controller or a safety filter uses: ``env.unwrapped.robot``
(the sos_safety shape), ``env.unwrapped.control_dt`` (seconds), and per step ``info["pose"]``,
``info["reference"]`` and ``info["free_region"]`` (body frame), ``info["collision"]``,
``info["collisions"]``, ``info["clearance"]``, ``info["timings"]``.

``gym.make_vec("SOSNav/Forest-v0" | "SOSNav/LTurn-v0" | "SOSNav/Map-v0", num_envs=N,
vectorization_mode="vector_entry_point", **kwargs)`` steps N worlds with batched lidar
(:mod:`envs.vector`; closed-form backend, ``physics="analytic"``, unless ``physics`` is given).
"""

from gymnasium.envs.registration import register, registry

from . import _pybullet  # noqa: F401  (first: loads PyBullet without its banner)
from .crowd import CrowdEnv
from .faults import Faults
from .forest import ForestEnv
from .forest3d import Forest3DEnv
from .indoor import IndoorA1Env
from .lturn import LTurnEnv
from .map_env import MapEnv
from .metrics import EpisodeRecorder, episode_metrics
from .occupancy_map import OccupancyMap
from .world_map import WorldMap

_ENVS = {
    "SOSNav/LTurn-v0": ("envs.lturn:LTurnEnv", 3000),  # 60 s at 50 Hz
    "SOSNav/Forest-v0": ("envs.forest:ForestEnv", 15000),  # 300 s at 50 Hz
    "SOSNav/IndoorA1-v0": ("envs.indoor:IndoorA1Env", 6000),  # 120 s at 50 Hz
    "SOSNav/Map-v0": ("envs.map_env:MapEnv", 15000),  # 300 s at 50 Hz
    "SOSNav/Crowd-v0": ("envs.crowd:CrowdEnv", 6000),  # 120 s at 50 Hz
    "SOSNav/Forest3D-v0": ("envs.forest3d:Forest3DEnv", 1500),  # 150 s at 10 Hz
}
#: ``gym.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point")`` (:mod:`envs.vector`).
_VECTOR = {
    "SOSNav/LTurn-v0": "envs.vector:lturn_vector_env",
    "SOSNav/Forest-v0": "envs.vector:forest_vector_env",
    "SOSNav/Map-v0": "envs.vector:map_vector_env",
}
for _id, (_entry, _steps) in _ENVS.items():
    if _id not in registry:
        register(id=_id, entry_point=_entry, vector_entry_point=_VECTOR.get(_id), max_episode_steps=_steps)

__all__ = [
    "CrowdEnv",
    "EpisodeRecorder",
    "Faults",
    "Forest3DEnv",
    "ForestEnv",
    "IndoorA1Env",
    "LTurnEnv",
    "MapEnv",
    "OccupancyMap",
    "WorldMap",
    "episode_metrics",
]
