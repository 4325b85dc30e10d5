"""Conversion of settings and records to JSON-serialisable Python values."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np


def jsonable(x):
    """``x`` with dataclasses and dicts as dicts (string keys), tuples and arrays as lists,
    NumPy scalars as Python numbers, and non-finite floats as the strings ``"nan"``,
    ``"inf"`` or ``"-inf"`` (JSON has no such numbers)."""
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {f.name: jsonable(getattr(x, f.name)) for f in dataclasses.fields(x)}
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (np.integer, int)):
        return int(x)
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(x) else str(float(x))
    return x


def loads(text: str, where: str):
    """The JSON value of ``text`` (``json.loads``); ``ValueError`` naming ``where`` (a file)
    when it is nested too deeply for the parser (which would raise ``RecursionError``)."""
    try:
        return json.loads(text)
    except RecursionError:
        raise ValueError(f"{where}: not a readable JSON file (nested too deeply for Python's JSON parser)") from None
