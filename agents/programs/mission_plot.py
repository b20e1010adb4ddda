"""The mission PNG: the true field with the paths, the fleet's final posterior mean with its
final Voronoi cells, and the regret curves, side by side (`hotspot run`, `hotspot replay report`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from agents.gp.hyper import Hyper
from agents.gp.posterior import GridGP
from field import samples
from logs.cells import voronoi_polygons


def preload(first=()):
    """Import the modules `first` (names), then matplotlib's figure and Agg canvas, on a daemon
    thread (about 0.5 s of CPU for matplotlib, 0.3-0.6 s for scipy.optimize, which the final fit
    needs), so that a runner which calls this while its robots fly does not pay it serially after
    the mission, when the other core is idle (docs/notes/fleet-speed-and-scale.md). Returns the
    thread; `plot_mission` imports the same modules (an import in progress is waited for, never
    run twice)."""
    import importlib
    import threading

    def load():
        try:
            for name in first:
                importlib.import_module(name)
            from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: F401
            from matplotlib.figure import Figure  # noqa: F401
        except Exception:  # plot_mission reports it where it matters
            pass

    t = threading.Thread(target=load, name="preload-matplotlib", daemon=True)
    t.start()
    return t


def mission_png(out_png, cfg, field, report: dict, summary: dict) -> Path:
    """The mission PNG from its summary and the lowest-id survivor's report: the paths over the
    true field; the posterior mean of that robot's final dataset under the final fit's
    hyperparameters, with the cells it computed last; and the pooled regret curves."""
    rows = samples.as_rows(report["samples"])
    grid = field.grid(cfg.grid_n)
    gp = GridGP(Hyper.from_dict(summary["final_fit"]["hyper"]), grid.points, capacity=max(len(rows), 1))
    if len(rows):
        gp.add(rows[:, samples.XY], rows[:, samples.VALUE])
    curves = summary.get("curves") or {}
    cells = report.get("cells") or {}
    b = field.box
    return plot_mission(out_png, grid.lon, grid.lat, field.truth(cfg.grid_n), gp.mean,
                        paths=summary.get("paths"), generators=cells.get("generators"), cell_ids=cells.get("ids"),
                        box=(b.lon_min, b.lon_max, b.lat_min, b.lat_max), hotspot=summary["hotspot"],
                        true_hotspot=summary["true_hotspot"],
                        curves={k: curves[k] for k in ("terminal_regret_pct", "avg_cumulative_regret_pct") if k in curves},
                        title=f"{cfg.mission}: {cfg.robots} robot(s), {cfg.planner}, {cfg.partition}, {cfg.field}")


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

    fig = Figure(figsize=(17, 5.4), dpi=100)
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
            # below the map, so it never hides a hotspot; a fixed place ("best" searches)
            ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=3, fontsize=7, frameon=False)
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
    # fixed margins rather than tight_layout (which draws the whole figure once more to measure
    # it); fast PNG compression: the picture costs a mission as little as it can
    fig.subplots_adjust(left=0.04, right=0.99, bottom=0.22, top=0.88 if title is not None else 0.93, wspace=0.18)
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, pil_kwargs={"compress_level": 1})
    return out
