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


def plot_mission(out_png, lon, lat, truth, mu, paths=None, generators=None, cell_ids=None, box=None,
                 hotspot=None, true_hotspot=None, curves=None, title=None) -> Path:
    """Write the mission PNG: the true field with the paths, the fleet's final posterior mean
    with the final Voronoi cells, and the regret curves, side by side.

    Plain arrays only (no Field object), so the runner and `replay report` can both call it:
    ``lon`` (W,), ``lat`` (H,), ``truth`` and ``mu`` (H, W) or (H*W,) row-major (``[i, j]`` at
    ``(lon[j], lat[i])``); ``paths`` a list of (n, 2) arrays (robot r's path, circle = start);
    ``generators`` (k, 2) the final cells' generators with ``cell_ids`` the robot ids they belong
    to (default 0..k-1), the cells clipped to ``box`` (lon_min, lon_max, lat_min, lat_max; default
    the grid's extent); ``hotspot`` the reported hotspot (red cross), ``true_hotspot`` (white
    star); ``curves`` {name: (T,) values per mission time 1..T} (e.g. ``terminal_regret_pct``,
    ``avg_cumulative_regret_pct``), drawn in the third panel. ValueError if shapes disagree.
    Returns the path written.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    lon = np.asarray(lon, dtype=np.float64).ravel()
    lat = np.asarray(lat, dtype=np.float64).ravel()
    shape = (lat.size, lon.size)
    imgs = {}
    for name, a in (("truth", truth), ("mu", mu)):
        a = np.asarray(a, dtype=np.float64)
        if a.size != lat.size * lon.size:
            raise ValueError(f"{name} must have len(lat) x len(lon) = {shape} values, got shape {a.shape}")
        imgs[name] = a.reshape(shape)
    bx = box if box is not None else (float(lon[0]), float(lon[-1]), float(lat[0]), float(lat[-1]))
    extent = tuple(float(v) for v in bx)
    paths = [] if paths is None else [np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in paths]
    gens = None if generators is None else np.asarray(generators, dtype=np.float64).reshape(-1, 2)
    ids = list(range(0 if gens is None else len(gens))) if cell_ids is None else list(cell_ids)
    if gens is not None and len(ids) != len(gens):
        raise ValueError(f"cell_ids has {len(ids)} ids for {len(gens)} generators")
    curves = dict(curves or {})

    fig = Figure(figsize=(17, 4.9), dpi=100)
    FigureCanvasAgg(fig)
    vmin, vmax = float(imgs["truth"].min()), float(imgs["truth"].max())
    colours = [f"C{r % 10}" for r in range(max(len(paths), (max(ids) + 1) if ids else 0, 1))]
    for k, (label, img) in enumerate((("true field and paths", imgs["truth"]),
                                      ("posterior mean and final cells", imgs["mu"]))):
        ax = fig.add_subplot(1, 3, k + 1)
        im = ax.imshow(img, origin="lower", extent=extent, cmap="viridis", vmin=vmin, vmax=vmax, aspect="auto",
                       interpolation="nearest")
        fig.colorbar(im, ax=ax, shrink=0.85)
        if true_hotspot is not None:
            ax.plot(*np.asarray(true_hotspot, float).ravel()[:2], marker="*", ms=15, color="white", mec="black",
                    ls="none", label="true hotspot")
        if hotspot is not None:
            ax.plot(*np.asarray(hotspot, float).ravel()[:2], marker="X", ms=12, color="red", mec="black", ls="none",
                    label="reported")
        if k == 0:
            for r, p in enumerate(paths):
                if len(p):
                    ax.plot(p[:, 0], p[:, 1], lw=1.2, color=colours[r], label=f"robot {r}")
                    ax.plot(p[0, 0], p[0, 1], marker="o", ms=6, color=colours[r], mec="black")
        elif gens is not None:
            from logs.cells import voronoi_polygons

            box_d = {"lon_min": extent[0], "lon_max": extent[1], "lat_min": extent[2], "lat_max": extent[3]}
            for poly, g, rid in zip(voronoi_polygons(gens, box_d), gens, ids):
                if len(poly) >= 3:
                    xy = np.array(poly + poly[:1])
                    ax.plot(xy[:, 0], xy[:, 1], color="white", lw=1.2)
                ax.plot(g[0], g[1], marker="x", ms=9, color=colours[rid % len(colours)], mew=2)
                ax.annotate(f"cell {rid}", (g[0], g[1]), xytext=(4, 4), textcoords="offset points", color="white")
        ax.set_xlim(extent[0], extent[1])
        ax.set_ylim(extent[2], extent[3])
        ax.set_xlabel("longitude")
        ax.set_ylabel("latitude")
        ax.set_title(label)
        if k == 0 and (paths or hotspot is not None):
            ax.legend(loc="best", fontsize=7, framealpha=0.6)
    ax = fig.add_subplot(1, 3, 3)
    for name, c in curves.items():
        c = np.asarray(c, dtype=np.float64).ravel()
        ax.plot(np.arange(1, c.size + 1), c, label=name)
    ax.set_xlabel("mission time")
    ax.set_ylabel("percent")
    ax.set_title("regret curves" if curves else "regret curves (none given)")
    if curves:
        ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    if title is not None:
        fig.suptitle(title)
    fig.tight_layout()
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    return out
