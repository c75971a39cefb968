"""sos-nav experiments: evaluation sweeps, the paper's reproductions and the ``sos-nav`` command.

* :mod:`sos_nav.evaluation`: jobs (world, method, robot, seed), the method registry and the
  process / Ray backends;
* :mod:`sos_nav.experiments`: :func:`reproduce_lturn`, :func:`reproduce_forest`,
  :func:`reproduce_indoor`, each writing Markdown + CSV + PNG;
* :mod:`sos_nav.reports`: the tables beside the paper's (:mod:`sos_nav.paper`) and the figures;
* :mod:`sos_nav.trajectory`: time-stamped SE(2) reference trajectories (CSV / NumPy);
* :mod:`sos_nav.tracking`: the trajectory-tracking runner and its reports (``sos-nav track``);
* :mod:`sos_nav.train`: stable-baselines3 training with and without the safety filter;
* :mod:`sos_nav.cli`: the ``sos-nav`` console script.
"""

from .evaluation import METHODS, WORLDS, Job, RunResult, run_job, run_jobs
from .experiments import reproduce_forest, reproduce_indoor, reproduce_lturn
from .tracking import TrackingOptions, TrackingResult, track
from .trajectory import ReferenceTrajectory

__all__ = [
    "METHODS",
    "WORLDS",
    "Job",
    "ReferenceTrajectory",
    "RunResult",
    "TrackingOptions",
    "TrackingResult",
    "reproduce_forest",
    "reproduce_indoor",
    "reproduce_lturn",
    "run_job",
    "run_jobs",
    "track",
]
