"""Validation of numeric constructor options, with errors that name the option."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from sos_safety import ConfigError, InputError


def check_real(name: str, value: Any) -> float:
    """``value`` as a float if it is a finite real number (a Python or NumPy int or float, not a
    bool); else :class:`~sos_safety.ConfigError` naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ConfigError(f"{name} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ConfigError(f"{name} must be finite, got {value!r}")
    return v


def check_number(name: str, value: Any, *, allow_zero: bool = False, maximum: float | None = None) -> float:
    """``value`` as a float if it is a finite number ``> 0`` (``>= 0`` with ``allow_zero``) and
    at most ``maximum``; else :class:`~sos_safety.ConfigError` naming ``name``."""
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or value < 0 or (value == 0 and not allow_zero) or (maximum is not None and value > maximum):
        bound = (">= 0" if allow_zero else "> 0") + (f" and <= {maximum:g}" if maximum is not None else "")
        raise ConfigError(f"{name} must be a finite number {bound}, got {value!r}")
    return float(value)


def check_action(action: Any, size: int, names: str) -> np.ndarray:
    """``action`` as a float64 vector of ``size`` finite numbers; else
    :class:`~sos_safety.InputError` naming the expected twist (``names``, e.g. ``"(vx, vy, wz)"``)."""
    a = np.asarray(action, dtype=float).reshape(-1)
    if a.shape != (size,):
        raise InputError(f"action must be a body twist {names} of shape ({size},), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"action contains NaN or inf: {a}")
    return a
