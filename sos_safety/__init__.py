"""sos_safety: certified geometry-aware safe twists for robots with real, non-circular shapes.

Implements Li et al., "Geometry-Aware Safety-Critical Local Reactive Controller for Robot
Navigation in Unknown and Cluttered Environments" (Sections II-IV) for planar robots.
"""

from .certify import Certificate, certify, certify_screw_motion
from .controller import ControllerConfig, SafeTwistController, Solution
from .exceptions import ConfigError, GeometryError, InputError, SOSSafetyError
from .geometry import Ellipse, Polygon, Polytope, Pose2D, SemialgebraicSet, Shape
from .kinematics import se2_exp
from .polynomials import Polynomial

__all__ = [
    "Certificate",
    "ConfigError",
    "ControllerConfig",
    "Ellipse",
    "GeometryError",
    "InputError",
    "Polygon",
    "Polynomial",
    "Polytope",
    "Pose2D",
    "SOSSafetyError",
    "SafeTwistController",
    "SemialgebraicSet",
    "Shape",
    "Solution",
    "certify",
    "certify_screw_motion",
    "se2_exp",
]

__version__ = "0.1.0"
