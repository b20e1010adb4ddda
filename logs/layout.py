"""The Foxglove layout for hotspot missions, shipped as package data (logs/data/hotspot-layout.json,
made by tools/foxglove/make_layout.py): `hotspot layout --out FILE` writes it out for Foxglove's
Layouts > Import from file."""

from __future__ import annotations

from importlib import resources
from pathlib import Path


def layout_text() -> str:
    """The layout's JSON text, as installed with the package."""
    return resources.files("logs").joinpath("data/hotspot-layout.json").read_text(encoding="utf-8")


def write_layout(out) -> Path:
    out = Path(out)
    out.write_text(layout_text(), encoding="utf-8")
    return out
