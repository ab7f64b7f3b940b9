"""The floor plan under the world view: the planner's traversability map as a PNG.

Drawn once, in the background (the map comes from the planner's on-disk cache, or is
built by ray casting the world the first time, which takes a while); the page puts the
robot's pose, the path its walking task follows and its trail over it as SVG in world
coordinates (`extent`).
"""

from __future__ import annotations

import io
import logging
import threading
import time

import numpy as np

log = logging.getLogger("overseer.dashboard")


class FloorPlan:
    """The PNG of a cell's traversability map, its extent and the sites; built on a thread."""

    def __init__(self, cell: str):
        self.cell = cell
        self.png: bytes | None = None
        self.extent: tuple[float, float, float, float] | None = None
        self.sites: dict[str, list[float]] = {}
        self.error = "the floor plan is being prepared"
        self.ready = threading.Event()

    def start(self) -> "FloorPlan":
        threading.Thread(target=self._build, name="dashboard-floorplan", daemon=True).start()
        return self

    def info(self) -> dict:
        return {"ready": self.png is not None, "error": self.error if self.png is None else "",
                "extent": list(self.extent) if self.extent else None, "sites": self.sites}

    def _build(self) -> None:
        t0 = time.monotonic()
        try:
            from services.planner.heightmap import load_or_build
            from services.planner.service import world_for_cell

            world = world_for_cell(self.cell)
            if not world.path.is_file():
                self.error = f"no world file for cell {self.cell!r} ({world.path}): no floor plan"
                return
            tmap = load_or_build(world)
            self.png = render(tmap)
            self.extent = tuple(float(v) for v in tmap.extent)
            self.sites = {k: [round(float(c), 3) for c in v] for k, v in tmap.sites.items()}
            self.error = ""
            log.info("floor plan ready in %.1f s", time.monotonic() - t0)
        except Exception as exc:  # the rest of the page works without it
            self.error = f"no floor plan: {type(exc).__name__}: {exc}"
            log.warning(self.error)
        finally:
            self.ready.set()


def render(tmap) -> bytes:
    """One pixel per map cell, north up: surface height where a footprint fits, grey where it
    cannot stand (walls, drops, the belt), pale where it can stand but does not fit."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    fits = tmap.free_any_yaw()
    h = np.asarray(tmap.height, dtype=float)
    lo, hi = (float(np.nanmin(h[fits])), float(np.nanmax(h[fits]))) if fits.any() else (0.0, 1.0)
    standable = tmap.terrain_ok & (h <= hi + tmap.params.robot.climb)
    norm = (np.nan_to_num(h, nan=lo) - lo) / max(hi - lo, 0.1)
    rgba = matplotlib.colormaps["viridis"](np.clip(norm, 0, 1) * 0.85 + 0.1)
    rgba[~standable] = (0.18, 0.2, 0.24, 1.0)
    nofit = standable & ~fits
    rgba[nofit] = rgba[nofit] * 0.45 + np.array([0.95, 0.75, 0.7, 1.0]) * 0.55
    buf = io.BytesIO()
    plt.imsave(buf, rgba[::-1], format="png")  # row 0 = lowest y: flip so north is up
    return buf.getvalue()
