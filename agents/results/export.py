"""`hotspot export DIR --out DIR2`: a mission's data in the formats a scientist opens next.

    samples.csv, samples.parquet  every sample the fleet took: robot (who measured it), origin,
                                  seq ((origin, seq) is the sample's identity), t (mission step),
                                  lon, lat (degrees), value (the noisy measurement, the field's
                                  units), true_value (the field there)
    paths.csv                     robot, t, lon, lat, heading (radians): each robot after each step
    posterior.nc                  NetCDF (CF-1.8): `mean` and `std` of the fleet's posterior at
                                  each surfacing, dims (time, lat, lon); time in mission steps;
                                  `robot` (time): whose posterior it is (the lowest-id robot that
                                  recorded that surfacing, as the live view shows)

Everything comes from the MCAP files alone (logs/mission_record.py), the same records `hotspot
replay report` rebuilds the science from. pandas, pyarrow and xarray are the optional `export`
extra; NetCDF is written by xarray through scipy (NetCDF-3, no C library needed).
"""

from __future__ import annotations

import base64
from pathlib import Path

import numpy as np

from agents.plan.config import ConfigError
from logs.mission_record import MissionRecord

INSTALL = "pip install 'hotspot-swarm[export]'  (or, in a clone: pip install -c constraints.txt -e '.[export]')"
#: foxglove.Grid numeric types by index (logs/schemas.NUMERIC_TYPES): the two the robots write
_GRID_DTYPES = {"FLOAT32": "<f4", "FLOAT64": "<f8"}


class ExportUnavailable(ConfigError):
    """The export extra is not installed (exit 2 with the install line)."""


# ---------------------------------------------------------------------- columns (numpy only)
def sample_columns(mr: MissionRecord) -> dict[str, np.ndarray]:
    keys = sorted(mr.samples)
    s = [mr.samples[k] for k in keys]
    return {"robot": np.array([int(r["origin"]) for r in s], dtype=np.int64),
            "origin": np.array([k[0] for k in keys], dtype=np.int64),
            "seq": np.array([k[1] for k in keys], dtype=np.int64),
            "t": np.array([int(r["t"]) for r in s], dtype=np.int64),
            "lon": np.array([float(r["lon"]) for r in s]), "lat": np.array([float(r["lat"]) for r in s]),
            "value": np.array([float(r["value"]) for r in s]),
            "true_value": np.array([float(r.get("true_value", np.nan)) for r in s])}


def path_columns(mr: MissionRecord) -> dict[str, np.ndarray]:
    rows = sorted((rid, int(st["t"]), float(st["pos"][0]), float(st["pos"][1]), float(st.get("heading", np.nan)))
                  for rid, steps in mr.steps.items() for st in steps)
    a = np.array(rows, dtype=float).reshape(-1, 5)
    return {"robot": a[:, 0].astype(np.int64), "t": a[:, 1].astype(np.int64), "lon": a[:, 2], "lat": a[:, 3],
            "heading": a[:, 4]}


def event_columns(mr: MissionRecord) -> dict[str, np.ndarray]:
    import json

    rows = sorted(((rid, e.get("t"), e.get("kind"), e.get("epoch"), e.get("peer"), e.get("detail") or {})
                   for rid, evs in mr.events.items() for e in evs), key=lambda r: (r[1] or 0, r[0]))
    return {"robot": np.array([r[0] for r in rows], dtype=np.int64),
            "t": np.array([-1 if r[1] is None else int(r[1]) for r in rows], dtype=np.int64),
            "kind": np.array([str(r[2]) for r in rows], dtype=object),
            "epoch": np.array([-1 if r[3] is None else int(r[3]) for r in rows], dtype=np.int64),
            "peer": np.array([-1 if r[4] is None else int(r[4]) for r in rows], dtype=np.int64),
            "detail": np.array([json.dumps(r[5], sort_keys=True) for r in rows], dtype=object)}


def decode_grid(g: dict) -> np.ndarray:
    """A recorded foxglove.Grid (logs/schemas.grid) as its H x W float64 values."""
    from logs.schemas import NUMERIC_TYPES

    dtype = _GRID_DTYPES[NUMERIC_TYPES[g["fields"][0]["type"]]]
    v = np.frombuffer(base64.b64decode(g["data"]), dtype=dtype)
    return v.reshape(-1, int(g["column_count"])).astype(np.float64)


def posterior_arrays(mr: MissionRecord) -> dict[str, np.ndarray]:
    """{time (S,), lon (W,), lat (H,), mean (S, H, W), std (S, H, W), robot (S,)}: per surfacing
    time, the posterior of the lowest-id robot that recorded one."""
    lon, lat = np.asarray(mr.field["lon"], float), np.asarray(mr.field["lat"], float)
    by_t: dict[int, tuple[int, dict]] = {}
    for rid in sorted(mr.surfaces):
        for s in mr.surfaces[rid]:
            g = s.get("grids") or {}
            if "mean" in g and "std" in g and int(s["t"]) not in by_t:
                by_t[int(s["t"])] = (rid, g)
    times = sorted(by_t)
    shape = (len(times), lat.size, lon.size)
    mean, std = np.empty(shape), np.empty(shape)
    for k, t in enumerate(times):
        g = by_t[t][1]
        mean[k], std[k] = decode_grid(g["mean"]), decode_grid(g["std"])
    return {"time": np.array(times, dtype=np.int64), "lon": lon, "lat": lat, "mean": mean, "std": std,
            "robot": np.array([by_t[t][0] for t in times], dtype=np.int64)}


def field_units(mr: MissionRecord) -> str:
    """CF units of the field's values: the recorded units, else by the field's kind."""
    u = (mr.field or {}).get("units")
    if u is None:
        u = "mg/m^3" if str((mr.config or {}).get("field", "")).startswith("chlorophyll") else "1"
    return {"mg/m^3": "mg m-3"}.get(u, u)


def posterior_dataset(arrays: dict, mr: MissionRecord):
    import xarray as xr

    units = field_units(mr)
    cfg = mr.config or {}
    ds = xr.Dataset(
        {"mean": (("time", "lat", "lon"), arrays["mean"],
                  {"long_name": "posterior mean of the field", "units": units}),
         "std": (("time", "lat", "lon"), arrays["std"],
                 {"long_name": "posterior standard deviation of the field", "units": units}),
         "robot": (("time",), arrays["robot"], {"long_name": "robot whose posterior this is", "units": "1"})},
        coords={"time": ("time", arrays["time"], {"long_name": "mission time of the surfacing", "units": "steps",
                                                  "axis": "T"}),
                "lat": ("lat", arrays["lat"], {"standard_name": "latitude", "long_name": "latitude",
                                               "units": "degrees_north", "axis": "Y"}),
                "lon": ("lon", arrays["lon"], {"standard_name": "longitude", "long_name": "longitude",
                                               "units": "degrees_east", "axis": "X"})},
        attrs={"Conventions": "CF-1.8", "title": f"hotspot-swarm mission {cfg.get('mission', '')}: fleet posterior "
                                                 f"at each surfacing",
               "source": "hotspot-swarm", "field": str(cfg.get("field", "")), "mission": str(cfg.get("mission", ""))})
    return ds


# ---------------------------------------------------------------------- the command
def _require():
    try:
        import pandas  # noqa: F401
        import pyarrow  # noqa: F401
        import xarray  # noqa: F401
    except ImportError as e:
        raise ExportUnavailable(f"hotspot export needs the export extra ({e.name} is missing): {INSTALL}") from None


def write_export(src, out) -> dict[str, Path]:
    """Write the four files into `out`; returns them by name."""
    _require()
    import pandas as pd

    from logs.mission_record import load_mission

    mr = load_mission(Path(src))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = {n: out / n for n in ("samples.csv", "samples.parquet", "paths.csv", "posterior.nc")}
    samples = pd.DataFrame(sample_columns(mr))
    samples.to_csv(files["samples.csv"], index=False)
    samples.to_parquet(files["samples.parquet"], index=False, engine="pyarrow")
    pd.DataFrame(path_columns(mr)).to_csv(files["paths.csv"], index=False)
    posterior_dataset(posterior_arrays(mr), mr).to_netcdf(files["posterior.nc"], engine="scipy")
    return files


def export_main(src, out) -> int:
    """`hotspot export DIR --out OUT`."""
    from logs.reader import RecordingError

    src = Path(src)
    if not src.is_dir():
        raise RecordingError(f"{src}: not a mission directory")
    files = write_export(src, out)
    print(f"wrote {', '.join(str(p) for p in files.values())}")
    return 0
