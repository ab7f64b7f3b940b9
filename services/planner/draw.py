"""A picture of a traversability map with a path: surface height, blocked cells, the
robot's footprint along the path, the sites.  matplotlib, no display needed."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from services.planner.heightmap import TraversabilityMap


def draw(tmap: TraversabilityMap, path: Path | str, waypoints=(), *, reference=None, title: str = "",
         footprints_every: float = 0.8) -> Path:
    """Write a PNG of the map: colour = surface height on cells that can be stood on, dark =
    blocked (walls, edges, drops, the belt), light hatch = where no footprint fits."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    xmin, xmax, ymin, ymax = tmap.extent
    fig, ax = plt.subplots(figsize=(7.6, 7.0), dpi=110)
    fits = tmap.free_any_yaw()
    lo, hi = (float(np.nanmin(tmap.height[fits])), float(np.nanmax(tmap.height[fits]))) if fits.any() else (0, 1)
    # cells that can be stood on but lie far above every place a footprint fits (wall tops)
    # are drawn as blocked: nothing can get there
    standable = tmap.terrain_ok & (tmap.height <= hi + tmap.params.robot.climb)
    h = np.where(standable, tmap.height, np.nan)
    im = ax.imshow(h, origin="lower", extent=(xmin, xmax, ymin, ymax), cmap="viridis", interpolation="nearest",
                   vmin=lo, vmax=max(hi, lo + 0.1))
    blocked = np.where(~standable, 1.0, np.nan)
    ax.imshow(blocked, origin="lower", extent=(xmin, xmax, ymin, ymax), cmap="Greys", vmin=0, vmax=1.2,
              interpolation="nearest")
    nofit = np.where(standable & ~fits, 1.0, np.nan)
    ax.imshow(nofit, origin="lower", extent=(xmin, xmax, ymin, ymax), cmap="Reds", vmin=0, vmax=3,
              alpha=0.55, interpolation="nearest")
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.03, label="surface height [m]")
    if reference is not None and len(reference):
        ref = np.asarray(reference)
        ax.plot(ref[:, 0], ref[:, 1], "--", color="white", lw=1.2, label="grid reference (any-angle)")
    wps = list(waypoints)
    if wps:
        xs = np.array([w.x for w in wps])
        ys = np.array([w.y for w in wps])
        ax.plot(xs, ys, "-", color="#ff7f0e", lw=2.2, label="OMPL path")
        rb = tmap.params.robot
        since, last = math.inf, None
        for k, w in enumerate(wps):
            if last is not None:
                since += math.hypot(w.x - last.x, w.y - last.y)
            last = w
            if since >= footprints_every or k == len(wps) - 1:
                since = 0.0
                c, s = math.cos(w.yaw), math.sin(w.yaw)
                hl, hw = rb.length / 2, rb.width / 2
                corners = [(w.x + c * u - s * v, w.y + s * u + c * v)
                           for u, v in ((hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw))]
                ax.add_patch(Polygon(corners, closed=True, fill=False, ec="#ff7f0e", lw=0.9))
                ax.plot([w.x, w.x + c * hl], [w.y, w.y + s * hl], color="#ff7f0e", lw=0.9)
    for name, (x, y, _z, _yaw) in tmap.sites.items():
        ax.plot([x], [y], "o", ms=4, color="red")
        ax.annotate(name, (x, y), textcoords="offset points", xytext=(4, 4), fontsize=7, color="white")
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal")
    if title:
        ax.set_title(title, fontsize=9)
    from matplotlib.patches import Patch
    handles, _ = ax.get_legend_handles_labels()
    handles += [Patch(color="#3a3a3a", label="blocked: walls, edges, drops, belt"),
                Patch(color="#c0606a", label="no footprint fits (any yaw)")]
    ax.legend(handles=handles, loc="lower right", fontsize=7, framealpha=0.75)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out
