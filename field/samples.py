"""A sample: one measurement of the field, as every room writes it.

A row is ``[origin, seq, t, lon, lat, value]``: the robot that measured it, its 0-based sequence
number on that robot (``(origin, seq)`` is the sample's identity), the mission time, the position
and the noisy measurement. Robots hold such rows (agents/robot.py), the wire carries them
(comms/messages.py), the logs record them, the outcome is computed from them.
"""

from __future__ import annotations

import numpy as np

COLUMNS = ("origin", "seq", "t", "lon", "lat", "value")
WIDTH = len(COLUMNS)
ORIGIN, SEQ, T, LON, LAT, VALUE = range(WIDTH)
#: the position columns
XY = slice(LON, LAT + 1)


def as_rows(rows) -> np.ndarray:
    """Rows as a float64 (N, 6) array (an empty list gives (0, 6))."""
    return np.asarray(rows, dtype=float).reshape(-1, WIDTH)
