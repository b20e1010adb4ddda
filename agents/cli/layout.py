"""`hotspot layout`: the Foxglove layout for hotspot missions (logs/layout.py)."""

from __future__ import annotations

OUT = "file"


def add_parser(sub, command) -> None:
    ly = command(sub, "layout", help="write the Foxglove layout for hotspot missions")
    ly.add_argument("--out", default="hotspot-layout.json", help="the file to write (default hotspot-layout.json)")


def main(a) -> int:
    from logs.layout import write_layout

    print(f"wrote {write_layout(a.out)}")
    return 0
