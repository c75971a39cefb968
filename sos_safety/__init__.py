"""sos_safety: certified geometry-aware safe twists for robots with real, non-circular shapes.

Implements Li et al., "Geometry-Aware Safety-Critical Local Reactive Controller for Robot
Navigation in Unknown and Cluttered Environments" (Sections II-IV) for planar robots and, in
the paper's general form, for 3D robots moving in SE(3) (:class:`Box`, :class:`Polyhedron`,
:class:`Ellipsoid` in free polyhedra), and a safety filter (:func:`certify_action`, the
gymnasium wrapper :class:`SafetyFilter`) that projects any proposed twist into the certified
safe set.
"""

from .action_filter import ActionCertifier, FilterResult, certify_action
from .certify import Certificate, certify, certify_screw_motion, certify_twist
from .controller import BatchSolution, ControllerConfig, SafeTwistController, Solution
from .exceptions import ConfigError, GeometryError, InputError, SOSSafetyError
from .geometry import Ellipse, Polygon, Polytope, Pose2D, SemialgebraicSet, Shape
from .geometry3d import Box, Ellipsoid, EllipticCylinder, Polyhedron, Pose3D, SemialgebraicSet3D, Shape3D, prism
from .kinematics import se2_exp, se2_log
from .kinematics3d import se3_exp
from .polynomials import Polynomial

__all__ = [
    "ActionCertifier",
    "BatchSolution",
    "Box",
    "Ellipsoid",
    "EllipticCylinder",
    "Polyhedron",
    "Pose3D",
    "SemialgebraicSet3D",
    "Shape3D",
    "prism",
    "se3_exp",
    "FilterResult",
    "SafetyFilter",
    "VectorSafetyFilter",
    "certify_action",
    "certify_twist",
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
    "se2_log",
]

__version__ = "0.1.0"


def __getattr__(name: str):
    # The gymnasium wrapper is imported on first use, so that the core needs no gymnasium.
    if name == "SafetyFilter":
        from .wrappers import SafetyFilter

        return SafetyFilter
    if name == "VectorSafetyFilter":
        from .wrappers import VectorSafetyFilter

        return VectorSafetyFilter
    raise AttributeError(f"module 'sos_safety' has no attribute {name!r}")
