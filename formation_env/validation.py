"""Type and range checks for options and configuration fields, with messages that name the option and the value.

Strings, bools where numbers are expected, non-integral counts and out-of-range values are rejected at
construction, never passed on to fail later inside numpy or numba with an unrelated message.
"""

from __future__ import annotations

import numbers
from typing import Any

import numpy as np


def check_bool(name: str, value: Any) -> bool:
    """``value`` if it is a bool (``numpy.bool_`` accepted), else ``TypeError`` naming ``name``."""
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be a bool, got {value!r} ({type(value).__name__})")
    return bool(value)


def check_int(name: str, value: Any, minimum: int | None = None, maximum: int | None = None) -> int:
    """``value`` as an int if it is a whole number inside the bounds.

    Integers and whole floats (``2.0``, ``1e7``) are accepted; a fraction (``2.7``, never truncated), a bool, a
    string or anything else is a ``TypeError`` naming ``name``.
    """
    whole_float = isinstance(value, numbers.Real) and not isinstance(value, numbers.Integral) and (
        np.isfinite(float(value)) and float(value).is_integer())
    if isinstance(value, (bool, np.bool_)) or not (isinstance(value, numbers.Integral) or whole_float):
        raise TypeError(f"{name} must be a whole number, got {value!r} ({type(value).__name__})")
    value = int(value)
    if minimum is not None and value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value!r}")
    if maximum is not None and value > maximum:
        raise ValueError(f"{name} must be <= {maximum}, got {value!r}")
    return value


def check_real(name: str, value: Any, low: float | None = None, high: float | None = None,
               low_open: bool = False, high_open: bool = False) -> float:
    """``value`` as a float if it is a finite real number (not a bool or a string) in the interval.

    ``low``/``high`` are inclusive unless ``low_open``/``high_open``.
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {value!r} ({type(value).__name__})")
    value = float(value)
    if not np.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if low is not None and (value < low or (low_open and value == low)):
        raise ValueError(f"{name} must be {'>' if low_open else '>='} {low}, got {value!r}")
    if high is not None and (value > high or (high_open and value == high)):
        raise ValueError(f"{name} must be {'<' if high_open else '<='} {high}, got {value!r}")
    return value
