"""Checks of single settings values that raise ``ValueError`` with one message form.

Every message reads ``"{name} must be <rule>[ (unit)]; got {value!r}"``. ``name`` is the
whole subject as the caller wants it shown, prefix included (``"Camera.width"``,
``"log_frames: rate_hz"``), so each caller keeps its own wording of where the value comes from.
"""

from __future__ import annotations

import math

import numpy as np


def _unit(unit: str | None) -> str:
    return f" ({unit})" if unit else ""


def integer_at_least(value, low: int, name: str, unit: str | None = None) -> int:
    """``value`` as a Python ``int`` when it is an integer (``int`` or a NumPy integer; not a
    ``bool``, which is an ``int`` to Python but never a count or an index here) ``>= low``.

    ``ValueError("{name} must be an integer >= {low}[ (unit)]; got {value!r}")`` otherwise.
    """
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}{_unit(unit)}; got {value!r}")
    return int(value)


def at_least(value, low, name: str, *, unit: str | None = None, finite: bool = False):
    """``value`` unchanged when ``value >= low`` (so NaN fails) and, with ``finite``, it is finite
    (without it, ``inf`` passes).

    ``ValueError("{name} must be >= {low}[ (unit)]; got {value!r}")`` otherwise. The comparison
    comes first, so a value that is not a number raises the ``TypeError`` of ``>=``.
    """
    if not (value >= low and (not finite or math.isfinite(value))):
        raise ValueError(f"{name} must be >= {low}{_unit(unit)}; got {value!r}")
    return value


def above(value, low, name: str, *, unit: str | None = None, finite: bool = False):
    """``value`` unchanged when ``value > low`` (so NaN fails) and, with ``finite``, it is finite
    (without it, ``inf`` passes).

    ``ValueError("{name} must be > {low}[ (unit)]; got {value!r}")`` otherwise. The comparison
    comes first, so a value that is not a number raises the ``TypeError`` of ``>``.
    """
    if not (value > low and (not finite or math.isfinite(value))):
        raise ValueError(f"{name} must be > {low}{_unit(unit)}; got {value!r}")
    return value


def real_number(value, name: str, unit: str | None = None) -> float:
    """``value`` as a Python ``float`` when it is a real number (``int``, ``float`` or a NumPy
    integer or float; not a ``bool``, not a string: ``"0.04"`` is refused, not read).

    ``ValueError("{name} must be a number[ (unit)]; got {value!r} (its type)")`` otherwise.
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number{_unit(unit)}; got {value!r} ({type(value).__name__})")
    return float(value)


def plausible_length(value, name: str, most: float, *, signed: bool = False) -> float:
    """``value`` (m) as a ``float`` when it is a finite number > 0 (with ``signed``: of any
    sign) whose size is at most ``most`` (m): the bound catches a length given in mm, as
    :class:`jaxpush.Params` does for its lengths.

    ``ValueError("{name} must be a length ... (m; a length in mm?); got {value!r}")`` otherwise.
    """
    v = real_number(value, name, "m")
    if not (math.isfinite(v) and (signed or v > 0) and abs(v) <= most):
        rule = f"of size <= {most}" if signed else f"> 0 and <= {most}"
        raise ValueError(f"{name} must be a finite length {rule} (m; a length in mm?); got {value!r}")
    return v
