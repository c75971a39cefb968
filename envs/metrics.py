"""The paper's metrics (Sec. IV-A.2), computed the same way for every method from a recorded episode.

Definitions (per run):

* **pose tracking error**: root-mean-square, over the control steps, of the distance from the
  robot's position to the local reference path it was given at that step (``info["local_path"]``:
  the global path, or the JPS path when replanned; the corridor centreline in the L-turn), m;
* **collisions**: number of contact onsets of the robot's true body on the whole motion between
  control steps (``info["collisions"]`` at the end; :meth:`envs.base.PlanarNavEnv._judge_contact`);
  ``footprint_collisions`` the same for the footprint prism the controllers certify, and
  ``max_penetration`` the deepest penetration of the true body, m;
* **at-fault collisions**: contact onsets the robot is responsible for: every contact with a static
  obstacle, and a contact with a moving obstacle at an instant when the robot was moving
  (``info["at_fault_collisions"]``); ``mover_collisions`` counts every contact with a mover and
  ``not_at_fault_collisions`` those where the robot stood still (a person walked into it);
* **success**: the goal was reached (``info["is_success"]``) with zero at-fault collisions (and
  no fall); without moving obstacles every collision is at fault;
* **average speed**: path length over traversing time, m/s; **falls** (legged robots);
* **eta** ``= D_a / D_s``: driven path length over the straight start-goal distance;
* **traversing time**: simulated seconds until the goal was reached (or the episode ended);
* **map processing time**: per step, the free-region extraction (``info["timings"]["free_region"]``),
  or what the agent reports as its own map processing (the RMP baseline's SDF/GDF), ms;
* **optimization time**: the controller's solve time per step (reported by the agent), ms.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .polyline import Polyline


@dataclass
class EpisodeRecorder:
    """Collects what :func:`episode_metrics` needs, one :meth:`add` per ``reset``/``step`` info.

    Args:
        control_dt: the environment's control period, seconds.
    """

    control_dt: float
    poses: list = field(default_factory=list)  # (x, y, yaw) per step
    path_distances: list = field(default_factory=list)
    map_times: list = field(default_factory=list)
    solve_times: list = field(default_factory=list)
    clearances: list = field(default_factory=list)
    penetrations: list = field(default_factory=list)
    collisions: int = 0
    footprint_collisions: int = 0
    at_fault_collisions: int = 0
    mover_collisions: int = 0
    not_at_fault_collisions: int = 0
    falls: int = 0  # legged robots (info["falls"])
    success: bool = False
    start: np.ndarray | None = None
    goal: np.ndarray | None = None

    def add(self, info: dict, solve_time: float | None = None, map_time: float | None | str = "env") -> None:
        """Record one step's ``info`` and the controller's solve time for it, if any.

        ``map_time="env"`` records the env's free-region time as the map processing; an agent
        with its own map passes its time instead (``None``: no map was processed this step).
        """
        pose = info["pose"]
        p = pose.translation
        if self.start is None:
            self.start = p
            self.goal = info["goal"].translation
        self.poses.append(pose.as_array())
        path = info.get("local_path")
        if path is not None and len(path) >= 2:
            self.path_distances.append(Polyline(path).project(p)[1])
        if isinstance(map_time, str):
            if map_time != "env":
                raise ValueError(f"map_time must be a number, None or 'env', got {map_time!r}")
            map_time = info["timings"]["free_region"]
        if map_time is not None:
            self.map_times.append(map_time)
        self.clearances.append(info["clearance"])
        self.penetrations.append(info.get("penetration", 0.0))
        if solve_time is not None:
            self.solve_times.append(solve_time)
        self.collisions = int(info["collisions"])
        self.footprint_collisions = int(info.get("footprint_collisions", self.collisions))
        self.at_fault_collisions = int(info.get("at_fault_collisions", self.collisions))
        self.mover_collisions = int(info.get("mover_collisions", 0))
        self.not_at_fault_collisions += int(bool(info.get("mover_collision")) and not info.get("at_fault_collision"))
        self.falls = int(info.get("falls", 0))
        self.success = self.success or bool(info.get("is_success", False))


def _stats(values) -> dict:
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        return {"min": float("nan"), "max": float("nan"), "avg": float("nan")}
    return {"min": float(v.min()), "max": float(v.max()), "avg": float(v.mean())}


def episode_metrics(record: EpisodeRecorder) -> dict:
    """The metrics of one recorded run (see the module docstring for the definitions)."""
    P = np.asarray(record.poses, dtype=float).reshape(-1, 3)[:, :2]
    driven = float(np.hypot(*np.diff(P, axis=0).T).sum()) if len(P) > 1 else 0.0
    straight = float(np.hypot(*(record.goal - record.start))) if record.start is not None else float("nan")
    d = np.asarray(record.path_distances, dtype=float)
    steps = max(len(P) - 1, 0)
    return {
        "tracking_error": float(np.sqrt(np.mean(d**2))) if d.size else float("nan"),
        "collisions": record.collisions,
        "success": bool(record.success and record.at_fault_collisions == 0 and record.falls == 0),
        "reached_goal": bool(record.success),
        "eta": driven / straight if straight > 0 else float("nan"),
        "path_length": driven,
        "traversing_time": steps * record.control_dt,
        "average_speed": driven / (steps * record.control_dt) if steps else float("nan"),
        "falls": record.falls,
        "map_processing_ms": {k: 1e3 * v for k, v in _stats(record.map_times).items()},
        "optimization_ms": {k: 1e3 * v for k, v in _stats(record.solve_times).items()},
        "min_clearance": float(np.min(record.clearances)) if record.clearances else float("nan"),
        "max_penetration": float(np.max(record.penetrations)) if record.penetrations else 0.0,
        "footprint_collisions": record.footprint_collisions,
        "at_fault_collisions": record.at_fault_collisions,
        "mover_collisions": record.mover_collisions,
        "not_at_fault_collisions": record.not_at_fault_collisions,
        "steps": steps,
    }
