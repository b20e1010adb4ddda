"""One validation vocabulary (in the manner of scikit-learn's `_param_validation`) and the one
validator of point arrays.

A constraint says what a value may be and how to say it: :class:`Interval` (an integer or a
finite number between bounds, each open or closed) and :class:`Options` (one of a fixed set).
Each caller keeps its own error type and its own message prefix (a configuration key, a faults
file's path, a flag) and words the rest with ``describe()``:
``f"{name} must be {c.describe()}, got {value!r}"``. The configuration (agents/plan/config.py),
the faults file (comms/faults.py) and the CLI's flags (agents/cli/) use it.

:func:`as_points` is the one check of (lon, lat) point arrays for the world and the brain
(field/, agents/gp/, agents/planning/): a float64 (N, 2) array, a single (2,) point as (1, 2), an
empty sequence as (0, 2), every coordinate finite; ``nonempty`` where a caller needs N >= 1.
It lives here, in the bottom room, so that every room may use it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

#: how `closed` names an interval's closed ends
_ENDS = {"both": ("[", "]"), "left": ("[", ")"), "right": ("(", "]"), "neither": ("(", ")")}


@dataclass(frozen=True)
class Interval:
    """An integer (`kind` int) or a finite real number (`kind` float) in [lo, hi], each bound
    None for unbounded and open or closed as `closed` says ("both", "left", "right", "neither").
    `label` names the kind of value in messages ("an integer", "a number", "a probability")."""

    kind: type
    lo: Any = None
    hi: Any = None
    closed: str = "both"
    label: str | None = None

    def __post_init__(self):
        if self.kind not in (int, float):
            raise ValueError(f"Interval kind must be int or float, got {self.kind!r}")
        if self.closed not in _ENDS:
            raise ValueError(f"Interval closed must be one of {sorted(_ENDS)}, got {self.closed!r}")

    def holds(self, v) -> bool:
        """Python numbers only (a configuration is JSON): a bool is no number, and a numpy integer
        is refused where a record must serialise."""
        if isinstance(v, bool):
            return False
        if self.kind is int:
            if not isinstance(v, int):
                return False
        elif not isinstance(v, (int, float)) or not math.isfinite(v):
            return False
        lo_ok = self.lo is None or (v >= self.lo if self.closed in ("both", "left") else v > self.lo)
        hi_ok = self.hi is None or (v <= self.hi if self.closed in ("both", "right") else v < self.hi)
        return bool(lo_ok and hi_ok)

    def describe(self) -> str:
        label = self.label or ("an integer" if self.kind is int else "a number")
        lb, rb = _ENDS[self.closed]
        if self.lo is not None and self.hi is not None:
            return f"{label} in {lb}{self.lo}, {self.hi}{rb}"
        if self.lo is not None:
            if lb == "(" and self.lo == 0 and self.kind is float and self.label is None:
                return "a positive number"
            return f"{label} {'>=' if lb == '[' else '>'} {self.lo}"
        if self.hi is not None:
            return f"{label} {'<=' if rb == ']' else '<'} {self.hi}"
        return label


@dataclass(frozen=True)
class Options:
    """One of `values` (compared with ==; a bool is never taken for 0 or 1)."""

    values: tuple

    def holds(self, v) -> bool:
        if isinstance(v, bool) and not any(isinstance(o, bool) for o in self.values):
            return False
        try:
            return v in self.values
        except TypeError:  # an unhashable or incomparable value is not an option
            return False

    def describe(self) -> str:
        return f"one of {', '.join(str(o) for o in self.values)}"


#: a probability, as faults files and flags give it
PROBABILITY = Interval(float, 0, 1, label="a probability")


def as_points(pts, name: str = "points", *, nonempty: bool = False) -> np.ndarray:
    """`pts` as a float64 (N, 2) array of (lon, lat): a single (2,) point becomes (1, 2), an empty
    sequence (0, 2). Raises ValueError naming `name` for another shape, a non-finite coordinate,
    or (with `nonempty`) no point at all."""
    arr = np.asarray(pts, dtype=np.float64)
    if arr.ndim == 1 and arr.shape[0] == 2:
        arr = arr[None, :]
    elif arr.ndim == 1 and arr.shape[0] == 0:
        arr = arr.reshape(0, 2)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name} must have shape (N, 2) as (lon, lat), got {arr.shape}")
    if nonempty and arr.shape[0] == 0:
        raise ValueError(f"{name} must hold at least one point, got none")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got a non-finite coordinate")
    return arr
