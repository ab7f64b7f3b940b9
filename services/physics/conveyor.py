"""The roller conveyor and the box: belt speed control and the box's detected state.

The belt moves the box only through contact friction with its driven rollers (one
velocity actuator per roller, all given the same angular speed).  Nothing here sets the
box's position except `spawn_box`, which puts a *new* box on the belt (the paper's
"spawn box" event, a person placing a parcel).

Box state, detected from contacts and pose:
  on_belt   touches the belt frame or is within 3 mm of a roller (by mj_geomDistance), so
            a box rocking on the last roller as it tips off does not flicker off-belt
  at_end    on the belt with its front face within `END_ZONE` of the discharge end
  on_floor  rests on a walkable surface (geoms named floor_*) touching neither the belt
            nor the robot's tray
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from .world import BOX_HALF, World

MAX_SPEED = 0.5  # m/s, belt surface speed limit (either direction)
END_ZONE = 0.05  # m, front face this close to the end counts as "at the end"


class Conveyor:
    def __init__(self, world: World, conveyor_id: str = "belt"):
        self.world = world
        self.id = conveyor_id
        self.speed = 0.0

    def set_speed(self, speed: float) -> None:
        speed = float(speed)
        if not math.isfinite(speed) or abs(speed) > MAX_SPEED:
            raise ValueError(f"belt speed must be finite and within +-{MAX_SPEED} m/s, got {speed!r}")
        self.speed = speed

    def step(self) -> None:
        self.world.data.ctrl[self.world.roller_acts] = self.speed / self.world.roller_radius

    def measured_speed(self) -> float:
        w = self.world
        return float(np.mean(w.data.qvel[w.roller_dofs]) * w.roller_radius)

    # ---------------------------------------------------------------- the box
    def spawn_box(self) -> None:
        """Place a new box, at rest, at the `box_spawn` site on the belt."""
        w = self.world
        if not w.has_box:
            raise ValueError("the world has no box")
        q = w.data.qpos
        q[w.box_qadr:w.box_qadr + 3] = w.places["box_spawn"].pos
        q[w.box_qadr + 3:w.box_qadr + 7] = (1.0, 0.0, 0.0, 0.0)
        w.data.qvel[w.box_dadr:w.box_dadr + 6] = 0.0
        mujoco.mj_forward(w.model, w.data)

    def _box_touches(self) -> tuple[bool, bool, bool, bool]:
        """(belt, floor, tray, robot) contacts of the box geom."""
        w = self.world
        data = w.data
        n = data.ncon
        if n == 0:
            return False, False, False, False
        pairs = data.contact.geom[:n]
        mask = (pairs[:, 0] == w.box_geom) | (pairs[:, 1] == w.box_geom)
        if not mask.any():
            return False, False, False, False
        other = np.where(pairs[mask, 0] == w.box_geom, pairs[mask, 1], pairs[mask, 0])
        belt = bool(np.isin(other, w.roller_geoms).any() or np.isin(other, w.belt_geoms).any())
        floor = bool(np.isin(other, w.floor_geoms).any())
        tray = bool(w.has_robot and np.isin(other, w.tray_geoms).any())
        robot = bool(w.has_robot and np.isin(other, w.robot_geoms).any())
        return belt, floor, tray, robot

    def _near_roller(self, within: float = 0.003) -> bool:
        w = self.world
        pos = w.data.xpos[w.box_body]
        if abs(pos[1] - w.belt_y) > w.belt_half_width + 2 * BOX_HALF or pos[2] > w.belt_top + 4 * BOX_HALF:
            return False
        xs = w.data.geom_xpos[w.roller_geoms, 0]
        for g in w.roller_geoms[np.abs(xs - pos[0]) < 2 * BOX_HALF]:
            if mujoco.mj_geomDistance(w.model, w.data, int(w.box_geom), int(g), within, None) < within:
                return True
        return False

    def box_state(self) -> dict:
        w = self.world
        if not w.has_box:
            return {"box_present": False}
        pos = w.data.xpos[w.box_body]
        quat = w.data.xquat[w.box_body]
        belt, floor, tray, robot = self._box_touches()
        belt = belt or self._near_roller()
        if self.speed >= 0:  # the discharge end is the +x end; a reversed belt runs to the start
            at_end = belt and pos[0] + BOX_HALF >= w.belt_x[1] - END_ZONE
        else:
            at_end = belt and pos[0] - BOX_HALF <= w.belt_x[0] + END_ZONE
        return {
            "box_present": True,
            "box_x": float(pos[0]), "box_y": float(pos[1]), "box_z": float(pos[2]),
            "box_quat": [float(v) for v in quat],
            "box_speed": float(np.linalg.norm(w.data.qvel[w.box_dadr:w.box_dadr + 3])),
            "box_on_belt": belt,
            "box_at_end": bool(at_end),
            "box_on_floor": bool(floor and not belt and not tray),
            "box_touches_robot": robot,
        }

    def state(self) -> dict:
        return {"t": float(self.world.data.time), "speed": self.speed,
                "measured_speed": self.measured_speed(), **self.box_state()}
