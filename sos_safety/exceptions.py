"""Exceptions raised by sos_safety.

All of them derive from :class:`ValueError` so that callers who only care about "bad input"
can catch one type; the subclasses say which input was wrong.
"""

from __future__ import annotations


class SOSSafetyError(ValueError):
    """Base class of every error raised for bad input to sos_safety."""


class GeometryError(SOSSafetyError):
    """A robot shape or free region is malformed (non-convex, degenerate, empty, unbounded...)."""


class ConfigError(SOSSafetyError):
    """A :class:`~sos_safety.ControllerConfig` field is invalid."""


class InputError(SOSSafetyError):
    """A reference pose, twist or array passed at run time is invalid (NaN, wrong shape...)."""
