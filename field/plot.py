"""PNG pictures of a field, the robots' paths and the posterior mean (for `hotspot field show` and
`hotspot run`). matplotlib is imported inside the function, through its object API and the Agg
canvas (no pyplot, no global backend switch), so the science modules never load it.
"""
from __future__ import annotations

import math
import textwrap
from pathlib import Path

import numpy as np

from field.base import Field


def plot_field(field: Field, out_png, paths=None, mu_grid=None, hotspot=None, title=None,
               n: int = 130) -> Path:
    """Write `out_png`: the true field on its n x n grid with its hotspots (star: global maximum,
    numbered triangles: the others) and each robot's path (list of (N, 2) arrays; circle = start);
    if `mu_grid` ((m*m,) or (m, m) on the field's m x m grid) is given, a second panel shows the
    posterior mean; `hotspot` (lon, lat), the reported hotspot, is a red cross on every panel.
    For a field interpolated from grid data (`data_values`, NaN = no data), the cells without data
    are hatched on the true field; a field's `units` label the colour bar and its `caption` is
    printed under the figure. Returns the path written.
    """
    # local: matplotlib's figure costs 0.77 s of CPU, for a picture only
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import PolyCollection
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    box = field.box
    extent = (box.lon_min, box.lon_max, box.lat_min, box.lat_max)
    truth = field.grid(n).image(field.truth(n))
    images = [("true field", truth)]
    if mu_grid is not None:
        mu = np.asarray(mu_grid, dtype=np.float64)
        m = math.isqrt(mu.size)
        if m * m != mu.size:
            raise ValueError(f"mu_grid must be a square grid's values, got {mu.size} values")
        images.append(("posterior mean", field.grid(m).image(mu)))
    paths = [] if paths is None else [np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in paths]
    hs = field.hotspots(4)

    fig = Figure(figsize=(5.6 * len(images), 4.8), dpi=110)
    FigureCanvasAgg(fig)
    vmin, vmax = float(truth.min()), float(truth.max())
    for k, (label, img) in enumerate(images):
        ax = fig.add_subplot(1, len(images), k + 1)
        im = ax.imshow(img, origin="lower", extent=extent, cmap="viridis", vmin=vmin, vmax=vmax,
                       aspect="auto", interpolation="nearest")
        cb = fig.colorbar(im, ax=ax, shrink=0.85)
        if getattr(field, "units", None):
            cb.set_label(field.units)
        if k == 0:
            missing = _missing_cells(field)
            if missing is not None:
                ax.add_collection(PolyCollection(missing, facecolors=(0.6, 0.6, 0.6, 0.45),
                                                 edgecolors=(0.25, 0.25, 0.25, 0.9),
                                                 linewidths=0.0, hatch="xxx"))
        ax.plot(hs[0, 0], hs[0, 1], marker="*", ms=15, color="white", mec="black", ls="none",
                label="global max")
        for j, (x, y) in enumerate(hs[1:], start=2):
            ax.plot(x, y, marker="^", ms=9, color="white", mec="black", ls="none")
            off = (-12 if x > box.lon_max - 0.05 * box.width else 5,
                   -14 if y > box.lat_max - 0.05 * box.height else 5)  # keep labels inside
            ax.annotate(str(j), (x, y), xytext=off, textcoords="offset points", color="white")
        for r, p in enumerate(paths):
            if len(p):
                line, = ax.plot(p[:, 0], p[:, 1], lw=1.2, label=f"robot {r}" if len(paths) > 1
                                else "path")
                ax.plot(p[0, 0], p[0, 1], marker="o", ms=6, color=line.get_color(), mec="black")
        if hotspot is not None:
            hx, hy = np.asarray(hotspot, dtype=np.float64).ravel()[:2]
            ax.plot(hx, hy, marker="X", ms=12, color="red", mec="black", ls="none",
                    label="reported")
        ax.set_xlim(box.lon_min, box.lon_max)
        ax.set_ylim(box.lat_min, box.lat_max)
        ax.set_xlabel("longitude")
        ax.set_ylabel("latitude")
        ax.set_title(label)
        handles, _ = ax.get_legend_handles_labels()
        if k == 0 and _missing_cells(field) is not None:
            handles.append(Patch(facecolor=(0.6, 0.6, 0.6, 0.45), edgecolor=(0.25, 0.25, 0.25),
                                 hatch="xxx", label="no data (interpolated)"))
        if k == 0 and (paths or hotspot is not None or len(handles) > 1):
            ax.legend(handles=handles, loc="best", fontsize=7, framealpha=0.6)
    fig.suptitle(title if title is not None else field.name)
    caption = getattr(field, "caption", None)
    lines = textwrap.wrap(caption, 80 * len(images)) if caption else []
    if lines:
        fig.text(0.5, 0.005, "\n".join(lines), ha="center", va="bottom", fontsize=7)
    fig.tight_layout(rect=(0, 0.03 * len(lines), 1, 1))
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    return out


def _missing_cells(field: Field):
    """(N, 4, 2) corners of the data cells without data (NaN in `data_values`), or None.

    Cell edges are the midpoints between the data's centres (half a spacing beyond the ends)."""
    v = getattr(field, "data_values", None)
    if v is None or not np.isnan(v).any():
        return None

    def edges(c):
        c = np.asarray(c, dtype=np.float64)
        mid = 0.5 * (c[1:] + c[:-1])
        return np.concatenate(([c[0] - (mid[0] - c[0])], mid, [c[-1] + (c[-1] - mid[-1])]))

    ex, ey = edges(field.data_lon), edges(field.data_lat)
    i, j = np.nonzero(np.isnan(v))  # row i = lat, column j = lon
    x0, x1, y0, y1 = ex[j], ex[j + 1], ey[i], ey[i + 1]
    return np.stack([np.column_stack((x0, y0)), np.column_stack((x1, y0)),
                     np.column_stack((x1, y1)), np.column_stack((x0, y1))], axis=1)
