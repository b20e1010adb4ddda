"""Mission keys for message authentication (HMAC-SHA256, comms/messages.py).

A key file holds at least 16 bytes of secret (raw, or hex text). It must not be readable by
group or others: a key anyone on the machine can read authenticates nothing.
"""

from __future__ import annotations

import os
import stat


def read_key_file(path: str) -> bytes:
    try:
        st = os.stat(path)
    except OSError as e:
        raise ValueError(f"cannot read key file {path}: {e.strerror}") from None
    if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ValueError(f"key file {path} is accessible by group/others (mode {stat.S_IMODE(st.st_mode):o}); "
                         f"run: chmod 600 {path}")
    with open(path, "rb") as f:
        data = f.read().strip()
    try:
        key = bytes.fromhex(data.decode("ascii"))
    except (UnicodeDecodeError, ValueError):
        key = data
    if len(key) < 16:
        raise ValueError(f"key file {path} holds {len(key)} bytes; a mission key needs at least 16")
    return key
