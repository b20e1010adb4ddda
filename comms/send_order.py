"""Send orders: which of its own samples a robot puts first in a data message.

Under a byte budget (comms/faults.py ``[bandwidth]``) a receiver keeps the longest prefix of a
message that its link admits, so the order decides what arrives now and what waits for a later
surfacing. Each rule is a pure function of what the sender holds: the samples it is about to send
(``xy`` their positions, ``seq`` their sequence numbers), the positions of its own samples its
peers are known to hold already (``known_xy``) and, for ``ucb``, a score per sample. Each returns
a permutation of ``range(len(seq))``; ties go to the lower sequence number, so the order is
deterministic.

- ``oldest``: ascending sequence (what the protocol sent before budgets existed);
- ``newest``: descending sequence (the freshest view of where the sender is);
- ``spread``: farthest-point order (Gonzalez 1985): each next sample is the one farthest from
  every sample already chosen or already known to the peers, so a message cut after k samples
  covers the sender's path about evenly (the first, with nothing known, is the oldest);
- ``ucb``: descending ``mu + beta_t^(1/2) sigma`` in the sender's GP at each sample (paper
  section V's GP-UCB reward), so the samples where the sender expects a hotspot go first.
"""

from __future__ import annotations

import numpy as np

ORDERS = ("oldest", "newest", "spread", "ucb")


def _seq(seq) -> np.ndarray:
    s = np.asarray(seq, dtype=np.int64).reshape(-1)
    return s


def oldest(seq) -> np.ndarray:
    return np.argsort(_seq(seq), kind="stable")


def newest(seq) -> np.ndarray:
    s = _seq(seq)
    return np.lexsort((s, -s))


def spread(seq, xy, known_xy=None) -> np.ndarray:
    """Farthest-point order over ``xy`` (k, 2), seeded by ``known_xy`` (m, 2) when given.
    O(k (k + m)) vectorised per pick; ties to the lower sequence number."""
    s = _seq(seq)
    k = len(s)
    if k == 0:
        return np.zeros(0, dtype=np.int64)
    P = np.asarray(xy, dtype=float).reshape(k, 2)
    by_seq = np.argsort(s, kind="stable")
    P, s = P[by_seq], s[by_seq]  # positions in sequence order: argmax ties pick the lower seq
    K = None if known_xy is None else np.asarray(known_xy, dtype=float).reshape(-1, 2)
    if K is not None and len(K):
        d = np.min(np.linalg.norm(P[:, None, :] - K[None, :, :], axis=2), axis=1)
    else:
        d = np.full(k, np.inf)
    out = np.empty(k, dtype=np.int64)
    taken = np.zeros(k, dtype=bool)
    for n in range(k):  # one pick per sample to send (k is a surfacing's worth, not a grid)
        i = int(np.argmax(np.where(taken, -1.0, d)))
        out[n] = i
        taken[i] = True
        d = np.minimum(d, np.linalg.norm(P - P[i], axis=1))
    return by_seq[out]


def ucb(seq, score) -> np.ndarray:
    """Descending ``score``; ties to the lower sequence number."""
    s = _seq(seq)
    u = np.asarray(score, dtype=float).reshape(-1)
    if len(u) != len(s):
        raise ValueError(f"ucb needs one score per sample, got {len(u)} for {len(s)}")
    return np.lexsort((s, -u))


def order(rule: str, seq, xy=None, known_xy=None, score=None) -> np.ndarray:
    """The permutation of the samples ``seq`` that rule ``rule`` sends them in."""
    if rule == "oldest":
        return oldest(seq)
    if rule == "newest":
        return newest(seq)
    if rule == "spread":
        return spread(seq, xy, known_xy)
    if rule == "ucb":
        return ucb(seq, score)
    raise ValueError(f"unknown send order {rule!r}; expected one of {ORDERS}")
