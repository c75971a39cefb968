"""The paper's reported numbers (Li et al., Tables I-III and Sec. IV-C), to print beside ours.

Source: ../shared/paper/geometry-aware-sos-controller.tex, as collected in the project's
REFERENCES notes. Times are milliseconds unless the key says seconds.
"""

from __future__ import annotations

#: Table I, L-turn: SDP solve time (min, max, avg) in ms per robot geometry.
TABLE_I: dict[str, tuple[float, float, float]] = {
    "triangle": (8.71, 42.66, 15.36),
    "diamond": (10.35, 32.08, 16.14),
    "hexagon": (10.29, 63.27, 16.51),
    "ellipse": (10.93, 73.13, 22.53),
}

#: Tables II and III, forest, 30 runs, keyed by our method names.
FOREST: dict[str, dict[str, object]] = {
    "sos": {
        "tracking_error": (0.117, 0.272, 0.159),
        "collisions": (0, 0, 0.0),
        "success_rate": 1.00,
        "eta": 1.148,
        "map_processing_ms": 0.006,
        "optimization_ms": 22.8,
        "traversing_time_s": 91.0,
    },
    "rmp_conservative": {
        "tracking_error": (0.225, 0.336, 0.271),
        "collisions": (0, 2, 0.75),
        "success_rate": 0.73,
        "eta": 1.316,
        "map_processing_ms": 53.6,
        "optimization_ms": 1.52,
        "traversing_time_s": 101.1,
    },
    "rmp_aggressive": {
        "tracking_error": (0.249, 0.361, 0.282),
        "collisions": (0, 3, 1.27),
        "success_rate": 1.00,
        "eta": 1.273,
        "map_processing_ms": 60.5,
        "optimization_ms": 1.23,
        "traversing_time_s": 88.0,
    },
}

#: Sec. IV-C, Unitree A1 indoors: average speed (m/s) and average solve time (ms).
INDOOR_A1: dict[str, float] = {"average_speed": 0.4, "optimization_ms": 21.0}
