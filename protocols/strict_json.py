"""Strict JSON for the processes' event lines (``listening``, ``ready``, ``finished``, ...).

``json.dumps`` writes ``Infinity`` and ``NaN`` by default, which no strict JSON reader
accepts. :func:`dumps` writes a figure that is not a finite number as ``null`` (the
figure is undefined: a speed with no step timed, an altitude after a numerical failure)
and refuses anything else that JSON cannot carry.
"""

from __future__ import annotations

import json
import math
from typing import Any

__all__ = ["dumps", "finite_or_none"]


def finite_or_none(value: float) -> float | None:
    """``value``, or None where it is not a finite number."""
    return value if math.isfinite(value) else None


def _strict(obj: Any) -> Any:
    if isinstance(obj, float):
        return finite_or_none(obj)
    if isinstance(obj, dict):
        return {k: _strict(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_strict(v) for v in obj]
    return obj


def dumps(obj: Any, **kwargs: Any) -> str:
    """``json.dumps(obj, allow_nan=False)`` with every non-finite float written as null."""
    return json.dumps(_strict(obj), allow_nan=False, **kwargs)
