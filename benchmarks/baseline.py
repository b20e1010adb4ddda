"""A fixed machine-speed baseline, measured in the same run as a benchmark's absolute figures.

This machine is shared and noisy: an absolute time means little without the machine's state at
the time. ``baseline_s()`` is the CPU time of 200 Cholesky factorisations of a 350 x 350 SPD
matrix plus 200 cheap vector operations on 16,900 values (the GP's two kinds of work), single
BLAS thread as everywhere in the project. About 0.3 s on a quiet run here.
"""
from __future__ import annotations

import time

import numpy as np


def baseline_s() -> float:
    from threadpoolctl import threadpool_limits  # one BLAS thread, whatever loaded numpy first

    with threadpool_limits(limits=1, user_api="blas"):
        return _measure()


def _measure() -> float:
    rng = np.random.default_rng(0)
    a = rng.standard_normal((350, 350))
    s = a @ a.T + 350 * np.eye(350)
    v = rng.standard_normal(16900)
    t0 = time.process_time()
    for _ in range(200):
        np.linalg.cholesky(s)
        np.sqrt(np.abs(v)) * 3.0 + v
    return time.process_time() - t0
