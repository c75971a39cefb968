"""Agents that choose sos-nav actions.

* :class:`SOSTrackerAgent`: the paper's certified controller tracking the environment's local
  reference inside its free region.
"""

from .sos_tracker import SOSTrackerAgent, tracker_config

__all__ = ["SOSTrackerAgent", "tracker_config"]
