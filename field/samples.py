"""A sample: one measurement of the field, as every room writes it.

A row is ``[origin, seq, t, lon, lat, value]``: the robot that measured it, its 0-based sequence
number on that robot (``(origin, seq)`` is the sample's identity), the mission time, the position
and the noisy measurement. Robots hold such rows (agents/robot.py), the wire carries them
(comms/spec.py), the logs record them, the outcome is computed from them.

The have-vector of a set of identities is, per origin, the highest seq h such that seqs 0..h are
all held (-1: none): :func:`prefix_end` advances one entry, for the robot's dataset and for the
protocol's index of it alike.
"""

from __future__ import annotations

import numpy as np

COLUMNS = ("origin", "seq", "t", "lon", "lat", "value")
WIDTH = len(COLUMNS)
ORIGIN, SEQ, T, LON, LAT, VALUE = range(WIDTH)
#: the position columns
XY = slice(LON, LAT + 1)


def prefix_end(held, origin: int, end: int = -1) -> int:
    """The have-vector's entry of `origin` over `held` (a container of (origin, seq) identities),
    from a known entry `end` (seqs 0..end held): the highest h >= end such that every seq up to
    h is held."""
    while (origin, end + 1) in held:
        end += 1
    return end


def as_rows(rows) -> np.ndarray:
    """Rows as a float64 (N, 6) array (an empty list gives (0, 6))."""
    return np.asarray(rows, dtype=float).reshape(-1, WIDTH)
