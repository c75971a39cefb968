"""Agents that choose sos-nav actions.

* :class:`SOSTrackerAgent`: the paper's certified controller tracking the environment's local
  reference inside its free region.
* :mod:`agents.rl` (needs the ``rl`` extra): stable-baselines3 PPO and SAC on the forest, trained
  with and without :class:`sos_safety.SafetyFilter`.
"""

from .sos_tracker import SOSTrackerAgent, tracker_config

__all__ = ["SOSTrackerAgent", "tracker_config"]
