"""`hotspot export`: a mission's samples, paths and posterior as CSV, Parquet and NetCDF."""

from __future__ import annotations

OUT = "dir"


def add_parser(sub, command) -> None:
    xp = command(sub, "export", help="write a mission's samples, paths and posterior as CSV, Parquet and NetCDF")
    xp.add_argument("dir", help="a mission directory (hotspot run --out)")
    xp.add_argument("--out", required=True, help="directory for samples.csv, samples.parquet, paths.csv, posterior.nc")


def main(a) -> int:
    from agents.results.export import export_main

    return export_main(a.dir, a.out)
