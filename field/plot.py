"""PNG pictures of a field, the robots' paths and the posterior mean (for `hotspot field show` and
`hotspot run`). matplotlib is imported inside the function, through its object API and the Agg
canvas (no pyplot, no global backend switch), so the science modules never load it.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from field.base import Field


def plot_field(field: Field, out_png, paths=None, mu_grid=None, hotspot=None, title=None,
               n: int = 130) -> Path:
    """Write `out_png`: the true field on its n x n grid with its hotspots (star: global maximum,
    numbered triangles: the others) and each robot's path (list of (N, 2) arrays; circle = start);
    if `mu_grid` ((m*m,) or (m, m) on the field's m x m grid) is given, a second panel shows the
    posterior mean; `hotspot` (lon, lat), the reported hotspot, is a red cross on every panel.
    Returns the path written.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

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
        fig.colorbar(im, ax=ax, shrink=0.85)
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
        if k == 0 and (paths or hotspot is not None):
            ax.legend(loc="best", fontsize=7, framealpha=0.6)
    fig.suptitle(title if title is not None else field.name)
    fig.tight_layout()
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    return out
