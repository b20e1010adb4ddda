"""The posterior grids of a robot log as protobuf ``foxglove.Grid`` (the encoding Foxglove reads
with the schema in the file), and their values rounded to a fixed number of mantissa bits.

Why: the mean and std grids at every surfacing were ~79 % of a robot log as base64 inside JSON,
and float32 values with a full 23-bit mantissa leave a compressor little to find. Protobuf
carries the bytes themselves (no base64, no JSON); rounding to `MANTISSA_BITS` bits (round to
nearest, ties to even) zeroes the low bits, which zstd then finds. The relative error of a
rounded value is at most 2^-(MANTISSA_BITS + 1) (7.6e-6 for 16 bits: five significant digits,
far below any posterior's own uncertainty); the GP itself is float64 in memory and never reads
these grids. Sizes before and after: docs/notes/recording-compression.md.

`encode` uses the foxglove SDK's own message types (the bytes Foxglove expects); `decode` is a
reader of the protobuf wire format for this one message (no protobuf runtime needed) that gives
the JSON form `logs.schemas.grid` writes (``data`` base64), so every reader of the JSON grids
reads both. `load` is the one call for any recorded payload: JSON, else a protobuf grid.
"""

from __future__ import annotations

import base64
import json
import struct

import numpy as np
from foxglove.messages import Grid

SCHEMA_NAME = "foxglove.Grid"
ENCODING = "protobuf"  # message encoding; the schema's encoding is also "protobuf" (a FileDescriptorSet)
#: mantissa bits kept in a recorded float32 grid (float32 has 23)
MANTISSA_BITS = 16


def round_mantissa(values, bits: int | None = None) -> np.ndarray:
    """``values`` as float32 rounded to ``bits`` mantissa bits (default `MANTISSA_BITS`; round to
    nearest, ties to even); NaN and infinities unchanged. 23 returns the float32 values as they are."""
    v = np.ascontiguousarray(values, dtype="<f4")
    bits = MANTISSA_BITS if bits is None else int(bits)
    if not 0 <= bits <= 23:
        raise ValueError(f"mantissa bits must be in 0..23, got {bits}")
    drop = 23 - bits
    if drop == 0:
        return v.copy()
    u = v.view("<u4").astype(np.uint64)
    half = np.uint64(1 << (drop - 1))
    odd = (u >> np.uint64(drop)) & np.uint64(1)
    r = ((u + half - np.uint64(1) + odd) >> np.uint64(drop)) << np.uint64(drop)
    out = r.astype("<u4").view("<f4")
    return np.where(np.isfinite(v), out, v)


def schema_data() -> bytes:
    """The FileDescriptorSet of foxglove.Grid (and what it imports), as the SDK ships it."""
    return bytes(Grid.get_schema().data)


def encode(g: dict) -> bytes:
    """Protobuf bytes of a grid in the JSON form of `logs.schemas.grid` (``data`` base64 or bytes)."""
    from logs.live import to_sdk  # local: 10-16 ms of CPU the runner, which only reads grids, would pay

    data = g["data"]
    raw = base64.b64decode(data) if isinstance(data, str) else bytes(data)
    return to_sdk(SCHEMA_NAME, dict(g, data=raw)).encode()


# ---------------------------------------------------------------------------- wire-format reader
def _varint(b: bytes, i: int) -> tuple[int, int]:
    shift = out = 0
    while True:
        if i >= len(b) or shift > 63:
            raise ValueError("truncated or overlong varint")
        c = b[i]
        i += 1
        out |= (c & 0x7F) << shift
        if c < 0x80:
            return out, i
        shift += 7


def _fields(b: bytes):
    """(field number, wire type, value) of a message: ints for varint/fixed, bytes for LEN."""
    i = 0
    while i < len(b):
        key, i = _varint(b, i)
        num, wt = key >> 3, key & 7
        if wt == 0:
            v, i = _varint(b, i)
        elif wt == 1:
            if i + 8 > len(b):
                raise ValueError("truncated fixed64")
            v, i = b[i:i + 8], i + 8
        elif wt == 2:
            n, i = _varint(b, i)
            if i + n > len(b):
                raise ValueError("truncated length-delimited field")
            v, i = b[i:i + n], i + n
        elif wt == 5:
            if i + 4 > len(b):
                raise ValueError("truncated fixed32")
            v, i = struct.unpack("<I", b[i:i + 4])[0], i + 4
        else:
            raise ValueError(f"wire type {wt} not used by foxglove.Grid")
        yield num, wt, v


def _doubles(b: bytes, names: str, defaults: dict | None = None) -> dict:
    out = {k: 0.0 for k in names} | (defaults or {})
    for num, wt, v in _fields(b):
        if wt == 1 and 1 <= num <= len(names):
            out[names[num - 1]] = struct.unpack("<d", v)[0]
    return out


def decode(b: bytes) -> dict:
    """The JSON form (logs.schemas.grid, ``data`` base64) of protobuf foxglove.Grid bytes;
    ValueError if they are not one. Fields at their protobuf default (0, "") are absent from
    the bytes and filled in here."""
    b = bytes(b)
    g = {"timestamp": {"sec": 0, "nsec": 0}, "frame_id": "",
         "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 0.0}},
         "column_count": 0, "cell_size": {"x": 0.0, "y": 0.0}, "row_stride": 0, "cell_stride": 0,
         "fields": [], "data": b""}
    for num, wt, v in _fields(b):
        if num == 1 and wt == 2:
            ts = {n: x for n, _, x in _fields(v)}
            sec = ts.get(1, 0)
            g["timestamp"] = {"sec": sec - (1 << 64) if sec >= 1 << 63 else sec, "nsec": ts.get(2, 0) & 0xFFFFFFFF}
        elif num == 2 and wt == 2:
            g["frame_id"] = v.decode()
        elif num == 3 and wt == 2:
            for pn, pwt, pv in _fields(v):
                if pn == 1 and pwt == 2:
                    g["pose"]["position"] = _doubles(pv, "xyz")
                elif pn == 2 and pwt == 2:
                    g["pose"]["orientation"] = _doubles(pv, "xyzw")
        elif num in (4, 6, 7) and wt == 5:
            g[{4: "column_count", 6: "row_stride", 7: "cell_stride"}[num]] = int(v)
        elif num == 5 and wt == 2:
            g["cell_size"] = _doubles(v, "xy")
        elif num == 8 and wt == 2:
            f = {"name": "", "offset": 0, "type": 0}
            for fn, fwt, fv in _fields(v):
                if fn == 1 and fwt == 2:
                    f["name"] = fv.decode()
                elif fn == 2 and fwt == 5:
                    f["offset"] = int(fv)
                elif fn == 3 and fwt == 0:
                    f["type"] = int(fv)
            g["fields"].append(f)
        elif num == 9 and wt == 2:
            g["data"] = v
        else:
            raise ValueError(f"field {num} (wire type {wt}) is not one of foxglove.Grid's")
    g["data"] = base64.b64encode(g["data"]).decode()
    return g


def load(schema_name: str, data: bytes):
    """A recorded payload as an object: JSON, else (a ``foxglove.Grid`` channel) the decoded
    protobuf grid; None if neither."""
    try:
        return json.loads(data)
    except (ValueError, UnicodeDecodeError):
        pass
    if schema_name == SCHEMA_NAME:
        try:
            return decode(data)
        except (ValueError, UnicodeDecodeError):
            return None
    return None


__all__ = ["ENCODING", "MANTISSA_BITS", "SCHEMA_NAME", "decode", "encode", "load", "round_mantissa", "schema_data"]
