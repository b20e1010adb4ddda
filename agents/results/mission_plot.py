"""The mission PNG: the true field with the paths, the fleet's final posterior mean with its
final Voronoi cells, and the regret curves, side by side (`hotspot run`, `hotspot replay report`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from agents.gp.hyper import Hyper
from agents.gp.posterior import GridGP
from agents.results.metric_names import metric_label
from agents.system.warmup import figure_and_canvas
from field import samples
from logs.cells import voronoi_polygons
from logs.mission_files import LINKS_PNG


def mission_png(out_png, cfg, field, report: dict, summary: dict) -> Path:
    """The mission PNG from its summary and the lowest-id survivor's report: the paths and sample
    locations over the true field; the posterior mean and standard deviation of that robot's
    final dataset under the final fit's hyperparameters, with the cells it computed last; and the
    pooled regret curves with the detection times marked. `replay report` calls this with the
    same numbers rebuilt from the recordings, so both draw the same picture."""
    rows = samples.as_rows(report["samples"])
    grid = field.grid(cfg.grid_n)
    gp = GridGP(Hyper.from_dict(summary["final_fit"]["hyper"]), grid.points, capacity=max(len(rows), 1))
    if len(rows):
        gp.add(rows[:, samples.XY], rows[:, samples.VALUE])
    curves = summary.get("curves") or {}
    cells = report.get("cells") or {}
    b = field.box
    links = (summary.get("comms") or {}).get("links")
    if cfg.robots > 1 and cfg.faults and links:  # a fleet with faults: who heard whom
        plot_links(Path(out_png).with_name(LINKS_PNG), links, cfg.robots, title=f"{cfg.mission}: per-link delivery")
    return plot_mission(out_png, grid.lon, grid.lat, field.truth(cfg.grid_n), gp.mean, std=gp.std,
                        paths=summary.get("paths"), generators=cells.get("generators"), cell_ids=cells.get("ids"),
                        box=(b.lon_min, b.lon_max, b.lat_min, b.lat_max), hotspot=summary["hotspot"],
                        true_hotspot=summary["true_hotspot"], units=getattr(field, "units", None),
                        curves={k: curves[k] for k in ("terminal_regret_pct", "avg_cumulative_regret_pct",
                                                       "rmse_pct", "distance_pct") if k in curves},
                        detect_times=summary.get("detect_times"),
                        title=f"{cfg.mission}: {cfg.robots} robot(s), {cfg.planner}, {cfg.partition}, {cfg.field}")


def plot_mission(out_png, lon, lat, truth, mu, std=None, paths=None, generators=None, cell_ids=None, box=None,
                 hotspot=None, true_hotspot=None, curves=None, detect_times=None, units=None, title=None) -> Path:
    """Write the mission PNG, four panels: the true field with the paths and the sample
    locations; the fleet's final posterior mean with the final Voronoi cells; its standard
    deviation with the samples; the metric curves over mission time with the detection times.

    Plain arrays only (no Field object), so the runner and `replay report` can both call it:
    ``lon`` (W,), ``lat`` (H,), ``truth``, ``mu`` and ``std`` (H, W) or (H*W,) row-major
    (``[i, j]`` at ``(lon[j], lat[i])``); ``paths`` a list of (n, 2) arrays (robot r's start and
    then its samples' positions, circle = start); ``generators`` (k, 2) the final cells'
    generators with ``cell_ids`` the robot ids they belong to (default 0..k-1), clipped to
    ``box`` (lon_min, lon_max, lat_min, lat_max; default the grid's extent); ``hotspot`` the
    reported hotspot (red cross), ``true_hotspot`` (white star); ``curves`` {metric key: (T,)
    values per mission time 1..T}; ``detect_times`` [t of the k-th hotspot or None], marked on
    the curves; ``units`` the field's units, on the colour bars. ValueError if shapes disagree.
    Returns the path written.
    """
    Figure, FigureCanvasAgg = figure_and_canvas()

    lon = np.asarray(lon, dtype=np.float64).ravel()
    lat = np.asarray(lat, dtype=np.float64).ravel()
    shape = (lat.size, lon.size)
    imgs = {}
    for name, a in (("truth", truth), ("mu", mu), ("std", std)):
        if a is None:
            continue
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
    unit = f" ({units})" if units else " (field units)"

    fig = Figure(figsize=(14, 11), dpi=100)
    FigureCanvasAgg(fig)
    vmin, vmax = float(imgs["truth"].min()), float(imgs["truth"].max())
    colours = [f"C{r % 10}" for r in range(max(len(paths), (max(ids) + 1) if ids else 0, 1))]
    panels = [("true field, paths and samples", "truth", "viridis", f"true value{unit}"),
              ("posterior mean and final cells", "mu", "viridis", f"posterior mean{unit}")]
    if "std" in imgs:
        panels.append(("posterior standard deviation and samples", "std", "magma", f"posterior std{unit}"))
    for k, (label, key, cmap, cbar) in enumerate(panels):
        ax = fig.add_subplot(2, 2, k + 1)
        lim = dict(vmin=vmin, vmax=vmax) if key != "std" else {}
        im = ax.imshow(imgs[key], origin="lower", extent=extent, cmap=cmap, aspect="auto", interpolation="nearest",
                       **lim)
        fig.colorbar(im, ax=ax, shrink=0.9).set_label(cbar)
        if true_hotspot is not None:
            ax.plot(*np.asarray(true_hotspot, float).ravel()[:2], marker="*", ms=15, color="white", mec="black",
                    ls="none", label="true hotspot")
        if hotspot is not None:
            ax.plot(*np.asarray(hotspot, float).ravel()[:2], marker="X", ms=12, color="red", mec="black", ls="none",
                    label="reported hotspot")
        if key == "truth":
            for r, p in enumerate(paths):
                if len(p):
                    ax.plot(p[:, 0], p[:, 1], lw=1.0, color=colours[r], label=f"robot {r}")
                    ax.plot(p[1:, 0], p[1:, 1], ls="none", marker=".", ms=3, color=colours[r])
                    ax.plot(p[0, 0], p[0, 1], marker="o", ms=6, color=colours[r], mec="black")
        elif key == "std":
            for r, p in enumerate(paths):
                if len(p) > 1:
                    ax.plot(p[1:, 0], p[1:, 1], ls="none", marker=".", ms=3, color=colours[r],
                            label=f"robot {r}'s samples")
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
        ax.set_xlabel("longitude (degrees east)")
        ax.set_ylabel("latitude (degrees north)")
        ax.set_title(label)
        if key == "truth" and (paths or hotspot is not None):
            # below the map, so it never hides a hotspot; a fixed place ("best" searches)
            ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=4, fontsize=7, frameon=False)
    ax = fig.add_subplot(2, 2, 4)
    first = None
    for name, c in curves.items():
        c = np.asarray(c, dtype=np.float64).ravel()
        ax.plot(np.arange(1, c.size + 1), c, label=metric_label(name))
        first = c if first is None else first
    for k, t in enumerate(detect_times or []):
        if t is None:
            continue
        ax.axvline(t, color="0.5", lw=0.8, ls=":")
        y = first[min(int(t), first.size) - 1] if first is not None and first.size else 0.0
        ax.plot(t, y, marker="v", ms=8, color="black", ls="none",
                label="hotspot detected (k = 1, 2, ...)" if k == 0 else None)
        ax.annotate(f"{k + 1}", (t, y), xytext=(0, 7), textcoords="offset points", ha="center", fontsize=8)
    ax.set_xlabel("mission time (steps)")
    ax.set_ylabel("percent (of the field's range; distance: of the box's diagonal)")
    ax.set_title("metrics over the mission" if curves else "metrics over the mission (none given)")
    if curves:
        ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    if title is not None:
        fig.suptitle(title)
    # fixed margins rather than tight_layout (which draws the whole figure once more to measure
    # it); fast PNG compression: the picture costs a mission as little as it can
    fig.subplots_adjust(left=0.06, right=0.98, bottom=0.06, top=0.93 if title is not None else 0.96, wspace=0.18,
                        hspace=0.3)
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, pil_kwargs={"compress_level": 1})
    return out


def plot_links(out_png, links: dict, n: int, title: str | None = None) -> Path:
    """links.png: a heat map of each directed link's delivered share of the surfacings' exchanges
    (summary.json comms.links "i->j": sent, delivered, dropped, late, repaired), sender down,
    receiver across, each cell annotated delivered/sent and the dropped and late counts."""
    Figure, FigureCanvasAgg = figure_and_canvas()

    share = np.full((n, n), np.nan)
    text = {}
    for key, v in links.items():
        i, j = (int(x) for x in key.split("->"))
        if i < n and j < n and v.get("sent"):
            share[i, j] = 100.0 * v.get("delivered", 0) / v["sent"]
            text[i, j] = f"{v.get('delivered', 0)}/{v['sent']}\n-{v.get('dropped', 0)} ~{v.get('late', 0)}"
    size = 2.0 + 0.9 * n
    fig = Figure(figsize=(size + 1.5, size), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    im = ax.imshow(np.ma.masked_invalid(share), cmap="RdYlGn", vmin=0, vmax=100, origin="upper")
    fig.colorbar(im, ax=ax, shrink=0.85).set_label("delivered (% of exchanges sent)")
    for (i, j), t in text.items():
        ax.text(j, i, t, ha="center", va="center", fontsize=7 if n <= 8 else 5)
    ax.set_xticks(range(n))
    ax.set_yticks(range(n))
    ax.set_xlabel("receiver (robot id)")
    ax.set_ylabel("sender (robot id)")
    ax.set_title((title + "\n" if title else "") + "cell: delivered/sent, -dropped ~late", fontsize=9)
    fig.subplots_adjust(left=0.15, right=0.95, bottom=0.12, top=0.85)
    out = Path(out_png)
    fig.savefig(out, pil_kwargs={"compress_level": 1})
    return out
