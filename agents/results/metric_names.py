"""Readable names for the metric keys of summary.json and the experiment JSON, shared by the
tables (results_tables.py) and the pictures (mission_plot.py, experiments.py).

    terminal_regret_pct          -> terminal regret (%)
    avg_cumulative_regret_pct@1-100 -> avg. cumulative regret (%), mean over t = 1..100
    detect_time_2@r0.5           -> time to detect 2 hotspots (steps), radius 0.5
    rmse_pct@200                 -> RMSE (%) at t = 200
"""

from __future__ import annotations

import re

_BASE = {
    "terminal_regret_pct": "terminal regret (%)",
    "avg_cumulative_regret_pct": "avg. cumulative regret (%)",
    "rmse_pct": "RMSE (%)",
    "distance_pct": "distance to the hotspot (% of diagonal)",
    "wall_s": "wall time (s)",
}


def metric_label(key: str) -> str:
    """A metric key as a person reads it; an unknown key comes back with underscores as spaces."""
    name, _, suffix = key.partition("@")
    m = re.fullmatch(r"detect_time_(\d+)", name)
    if m:
        k = int(m.group(1))
        base = f"time to detect {k} hotspot{'s' if k != 1 else ''} (steps)"
    else:
        base = _BASE.get(name, name.replace("_", " "))
    if not suffix:
        return base
    if re.fullmatch(r"\d+-\d+", suffix):
        a, b = suffix.split("-")
        return f"{base}, mean over t = {a}..{b}"
    if re.fullmatch(r"\d+", suffix):
        return f"{base} at t = {suffix}"
    if suffix.startswith("r"):
        return f"{base}, radius {suffix[1:]}"
    return f"{base} @{suffix}"
