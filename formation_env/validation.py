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
               low_open: bool = False, high_open: bool = False, why: str = "") -> float:
    """``value`` as a float if it is a finite real number (not a bool or a string) in the interval.

    ``low``/``high`` are inclusive unless ``low_open``/``high_open``; ``why`` (e.g. the name of a physical bound) is
    added to an out-of-range message.
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {value!r} ({type(value).__name__})")
    value = float(value)
    if not np.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if low is not None and (value < low or (low_open and value == low)):
        raise ValueError(f"{name} must be {'>' if low_open else '>='} {low:g}, got {value!r}{why and f' ({why})'}")
    if high is not None and (value > high or (high_open and value == high)):
        raise ValueError(f"{name} must be {'<' if high_open else '<='} {high:g}, got {value!r}{why and f' ({why})'}")
    return value


MAX_STEPS = 2**62
"""Largest episode length [control steps]: the kernels count steps in int64, and the reference window reaches
``max_cycles + horizon + 1`` (horizon <= 10^4); 2^62 leaves that headroom (at 0.05 s a step it is 7 x 10^9 years)."""


def check_steps(name: str, value: Any) -> int:
    """An episode length or step count: a whole number in [1, ``MAX_STEPS``] (the rule of both envs' ``max_cycles``).

    A bool, a string, a fraction, NaN or inf is a ``TypeError``; below 1 or above ``MAX_STEPS`` a ``ValueError``.
    """
    return check_int(name, value, minimum=1, maximum=MAX_STEPS)


MAX_SEED = 2**63 - 1
"""Largest seed: seeds are stored and logged as int64 (numpy arrays of seeds, the evaluation's CSV columns), so that
every seed one env accepts can be handed to the other and read back."""


def check_seed(name: str, value: Any, allow_none: bool = True) -> int | None:
    """A seed: None (if ``allow_none``), or a whole number in [0, ``MAX_SEED``] given as an ``int`` or a numpy
    integer (never a bool, float, string or generator), returned as a Python ``int`` (what
    ``gymnasium.utils.seeding.np_random`` needs). The one rule of ``parallel_env`` and ``vector_env``."""
    if value is None and allow_none:
        return None
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an integer in [0, 2**63 - 1]{' or None' if allow_none else ''}, got "
                        f"{value!r} ({type(value).__name__})")
    value = int(value)
    if not 0 <= value <= MAX_SEED:
        raise ValueError(f"{name} must be an integer in [0, 2**63 - 1], got {value!r}")
    return value


def check_vector(name: str, value: Any, size: int, bound: float, unit: str, why: str = "") -> tuple[float, ...]:
    """``value`` as a tuple of ``size`` finite real numbers (no bools or strings), each of magnitude <= ``bound``
    (``why`` names the bound in the message)."""
    if isinstance(value, (str, bytes)) or np.ndim(value) != 1 or len(value) != size:
        raise ValueError(f"{name} must be {size} numbers [{unit}], got {value!r}")
    return tuple(check_real(f"{name}[{i}]", v, -bound, bound, why=why) for i, v in enumerate(value))
