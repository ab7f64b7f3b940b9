"""Terrain height under the feet, read from the MuJoCo world by ray casting.

This is the controller's "local awareness": it asks the world for the surface height at
a point by casting a ray straight down, ignoring the robot's own geoms (geom group 2,
see models/robots/quadruped.xml) and anything that is not part of the static building
(a box, a rolling belt).  Foothold selection moves a planned foothold along the
walking direction to the nearest spot whose surroundings are flat, so that feet land on
stair treads and not on their edges.
"""

from __future__ import annotations

import mujoco
import numpy as np

ROBOT_GEOM_GROUP = 2
_DOWN = np.array([0.0, 0.0, -1.0])


class HeightMap:
    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, robot_group: int = ROBOT_GEOM_GROUP):
        self.model = model
        self.data = data
        self.groups = np.ones(6, dtype=np.uint8)
        self.groups[robot_group] = 0
        self._geomid = np.zeros(1, dtype=np.int32)
        self._pnt = np.zeros(3)

    def height(self, x: float, y: float, from_z: float, default: float = 0.0,
               static_only: bool = True) -> float:
        """Surface height below (x, y), looking down from `from_z`.  With `static_only`
        (the default) surfaces of moving bodies are looked through, only the building
        counts: the box on the tray can overhang the front feet (nose down on stairs)."""
        z = from_z
        for _ in range(8):
            self._pnt[0], self._pnt[1], self._pnt[2] = x, y, z
            dist = mujoco.mj_ray(self.model, self.data, self._pnt, _DOWN, self.groups, 1, -1, self._geomid)
            if dist < 0:
                return default
            hit = z - dist
            if not static_only or self.model.body_weldid[self.model.geom_bodyid[self._geomid[0]]] == 0:
                return hit
            z = hit - 1e-4
        return default

    def foothold(self, x: float, y: float, direction: np.ndarray, from_z: float,
                 margin: float = 0.05, search: float = 0.10, step: float = 0.025,
                 flat_tol: float = 0.01) -> tuple[float, float, float]:
        """A flat foothold near (x, y): at least `margin` from any height change along
        `direction` (unit xy), searching up to `search` forward and backward."""
        d = np.asarray(direction, dtype=float)
        n = np.hypot(d[0], d[1])
        d = d / n if n > 1e-6 else np.array([1.0, 0.0])
        here = self.height(x, y, from_z)
        best = None
        offsets = [0.0]
        k = 1
        while k * step <= search + 1e-9:
            offsets += [k * step, -k * step]
            k += 1
        cache: dict[float, float] = {0.0: here}

        def h_at(o: float) -> float:
            key = round(o, 4)
            if key not in cache:
                cache[key] = self.height(x + d[0] * o, y + d[1] * o, from_z)
            return cache[key]

        for o in offsets:
            hc = h_at(o)
            if abs(h_at(o - margin) - hc) < flat_tol and abs(h_at(o + margin) - hc) < flat_tol:
                best = o
                break
        if best is None:
            return x, y, here
        return x + d[0] * best, y + d[1] * best, h_at(best)
