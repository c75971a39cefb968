"""Agents that choose sos-nav actions.

* :class:`SOSTrackerAgent`: the paper's certified controller tracking the environment's local
  reference inside its free region.
* :class:`RMPAgent` (:mod:`agents.rmp`): the Riemannian Motion Policies baseline of Mattamala et
  al. 2022, on SDF and geodesic fields of a local grid from the scan (:mod:`agents.fields`);
  "aggressive" and "conservative" presets, control points scaled to the robot, 10 Hz; not
  certified.
* :class:`CircleCBFAgent` (:mod:`agents.circle_cbf`): a control-barrier-function QP with the
  footprint covered by one or three circles; not certified.
* :class:`DWAAgent` (:mod:`agents.dwa`): the Dynamic Window Approach with DWB's critics and
  footprint collision checking against a local costmap of the scan (:mod:`agents.costmap`);
  not certified.
* :class:`MPPIAgent` (:mod:`agents.mppi`): Model Predictive Path Integral control with nav2
  MPPI's critics and a footprint collision critic on the same costmap; not certified.
* :mod:`agents.rl` (needs the ``rl`` extra): stable-baselines3 PPO and SAC on the forest, trained
  with and without :class:`sos_safety.SafetyFilter`.
"""

from .circle_cbf import CircleCBFAgent
from .dwa import DWAAgent, DWAParams
from .mppi import MPPIAgent, MPPIParams
from .rmp import RMPAgent
from .sos_tracker import SOSTrackerAgent, tracker_config

__all__ = [
    "CircleCBFAgent",
    "DWAAgent",
    "DWAParams",
    "MPPIAgent",
    "MPPIParams",
    "RMPAgent",
    "SOSTrackerAgent",
    "tracker_config",
]
