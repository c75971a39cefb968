"""Agents that choose sos-nav actions.

* :class:`SOSTrackerAgent`: the paper's certified controller tracking the environment's local
  reference inside its free region.
* :class:`RMPAgent` (:mod:`agents.rmp`): the Riemannian Motion Policies baseline of Mattamala et
  al. 2022, on SDF and geodesic fields of a local grid from the scan (:mod:`agents.fields`);
  "aggressive" and "conservative" presets, control points scaled to the robot, 10 Hz; not
  certified.
* :class:`CircleCBFAgent` (:mod:`agents.circle_cbf`): a control-barrier-function QP with the
  footprint covered by one or three circles; not certified.
* :mod:`agents.rl` (needs the ``rl`` extra): stable-baselines3 PPO and SAC on the forest, trained
  with and without :class:`sos_safety.SafetyFilter`.
"""

from .circle_cbf import CircleCBFAgent
from .rmp import RMPAgent
from .sos_tracker import SOSTrackerAgent, tracker_config

__all__ = ["CircleCBFAgent", "RMPAgent", "SOSTrackerAgent", "tracker_config"]
