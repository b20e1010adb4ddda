"""Mission keys for message authentication (HMAC-SHA256, comms/codec.py).

A key file holds at least 16 bytes of secret: 32 random bytes written as hex text is the
recommended form (``head -c 32 /dev/urandom | xxd -p -c 64 > mission.key; chmod 600 mission.key``);
any other content is used as raw bytes. Surrounding whitespace is ignored. The file must be a
regular file that group and others cannot read, write or execute: a key anyone on the machine can
read authenticates nothing. Every problem is a KeyFileError with a one-line message (exit 2).
"""

from __future__ import annotations

import os
import stat

from comms.errors import KeyFileError

MIN_KEY_BYTES = 16


def read_key_file(path: str) -> bytes:
    """The mission key held in `path`; KeyFileError if it is missing, exposed, unreadable or short."""
    try:
        st = os.stat(path)
    except OSError as e:
        raise KeyFileError(f"cannot read key file {path}: {e.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        raise KeyFileError(f"key file {path} is not a regular file")
    if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise KeyFileError(f"key file {path} is accessible by group/others (mode {stat.S_IMODE(st.st_mode):o}); "
                         f"run: chmod 600 {path}")
    try:
        with open(path, "rb") as f:
            data = f.read(1 << 16).strip()
    except OSError as e:
        raise KeyFileError(f"cannot read key file {path}: {e.strerror}") from None
    try:
        key = bytes.fromhex(data.decode("ascii"))
    except (UnicodeDecodeError, ValueError):
        key = data
    if len(key) < MIN_KEY_BYTES:
        raise KeyFileError(f"key file {path} holds {len(key)} bytes; a mission key needs at least {MIN_KEY_BYTES}")
    return key
