"""Argument checks shared by the modules that validate user numbers themselves."""

from __future__ import annotations

import math
from typing import Any

from .errors import InputError


def finite_number(value: Any, name: str, *, positive: bool = False, nonneg: bool = False) -> float:
    """``value`` as a finite float, or an :class:`InputError` naming ``name`` and the value.

    Booleans are refused (``True`` is not a gain); ``positive`` requires > 0, ``nonneg`` >= 0.
    """
    if isinstance(value, bool):
        raise InputError(f"{name}: expected a number, got {value!r}")
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name}: expected a number, got {value!r}") from exc
    if not math.isfinite(x):
        raise InputError(f"{name}: expected a finite number, got {value!r}")
    if positive and x <= 0:
        raise InputError(f"{name}: expected a number > 0, got {value!r}")
    if nonneg and x < 0:
        raise InputError(f"{name}: expected a number >= 0, got {value!r}")
    return x
