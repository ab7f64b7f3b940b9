"""Physical faults, injected only on request: a push on the robot's trunk, a knock on the box.

Each fault is an external force (and torque) on one body for a short time, applied
through `data.xfrc_applied` before each step; the consequences (a fall, a box on the
floor) are left to the physics and detected like any other.

A knock needs a box on the belt (refused otherwise, with the reason): it is the paper's
"box dropped" failure of the belt, not a way to throw a box off the robot's tray.  After a
knock the box is in the air for a few tenths of a second; `knocked_box_in_flight` tells
the service to refuse a `spawn_box` in that window, so a new box cannot replace the
knocked one before it lands and the drop (event 2) goes unseen.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .world import World

#: defaults that reliably topple the standing robot / clear the box off the belt
PUSH_FORCE = 450.0  # N, sideways on the trunk
PUSH_DURATION = 0.2  # s
PUSH_HEIGHT = 0.15  # m above the trunk centre where the push acts (adds a tipping torque)
KNOCK_FORCE = 30.0  # N, across the belt, into the room
KNOCK_DURATION = 0.15  # s
KNOCK_SETTLE = 3.0  # s after a knock during which a box touching nothing counts as in flight
MAX_FORCE = 2000.0  # N, refuse anything larger
MAX_DURATION = 2.0  # s
KINDS = ("push_robot", "knock_box")


@dataclass
class ActiveFault:
    kind: str
    body: int
    force: np.ndarray
    torque: np.ndarray
    until: float


class FaultInjector:
    def __init__(self, world: World):
        self.world = world
        self.active: list[ActiveFault] = []
        self._touched: set[int] = set()
        self.last_knock: float | None = None  # sim time of the latest knock_box

    def inject(self, kind: str, force: float | None = None, direction: float | None = None,
               duration: float | None = None) -> ActiveFault:
        """Start a fault.  `direction` is the push's heading in the world (rad); by default
        the robot is pushed to its left side and the box across the belt, into the room."""
        w = self.world
        if kind not in KINDS:
            raise ValueError(f"unknown fault {kind!r}; known: {', '.join(KINDS)}")
        for name, value, limit in (("force", force, MAX_FORCE), ("duration", duration, MAX_DURATION)):
            if value is not None and (not math.isfinite(value) or not 0 < value <= limit):
                raise ValueError(f"{name} must be in (0, {limit}], got {value!r}")
        if direction is not None and not math.isfinite(direction):
            raise ValueError(f"direction must be a finite angle in rad, got {direction!r}")
        if kind == "push_robot":
            if not w.has_robot:
                raise ValueError("the world has no robot to push")
            body = w.trunk
            if direction is None:
                rot = w.data.xmat[body].reshape(3, 3)
                direction = math.atan2(rot[1, 1], rot[0, 1])  # the trunk's +y axis (its left)
            mag, dur = force or PUSH_FORCE, duration or PUSH_DURATION
            lever = np.array([0.0, 0.0, PUSH_HEIGHT])
        else:
            if not w.has_box:
                raise ValueError("the world has no box to knock")
            st = self._box()
            if not st["box_on_belt"]:
                where = ("on the floor" if st["box_on_floor"] else "on the robot's tray" if self._box_on_tray()
                         else "off the belt (in the air)")
                raise ValueError(f"no box on the belt to knock: the box is {where} at "
                                 f"({st['box_x']:.2f}, {st['box_y']:.2f}, {st['box_z']:.2f})")
            body = w.box_body
            if direction is None:
                direction = math.pi / 2 if w.belt_y < 0 else -math.pi / 2  # away from the wall
            mag, dur = force or KNOCK_FORCE, duration or KNOCK_DURATION
            lever = np.zeros(3)
        f = mag * np.array([math.cos(direction), math.sin(direction), 0.0])
        fault = ActiveFault(kind, body, f, np.cross(lever, f), float(w.data.time) + dur)
        self.active.append(fault)
        if kind == "knock_box":
            self.last_knock = float(w.data.time)
        return fault

    def _box(self) -> dict:
        from .conveyor import Conveyor  # box detection (contacts) is the conveyor's; speed is irrelevant here

        return Conveyor(self.world).box_state()

    def _box_on_tray(self) -> bool:
        w = self.world
        if not w.has_robot:
            return False
        n = w.data.ncon
        pairs = w.data.contact.geom[:n]
        return bool(((pairs[:, 0] == w.box_geom) & np.isin(pairs[:, 1], w.tray_geoms)).any()
                    or ((pairs[:, 1] == w.box_geom) & np.isin(pairs[:, 0], w.tray_geoms)).any())

    def _box_touches_floor(self) -> bool:
        w = self.world
        n = w.data.ncon
        pairs = w.data.contact.geom[:n]
        return bool(((pairs[:, 0] == w.box_geom) & np.isin(pairs[:, 1], w.floor_geoms)).any()
                    or ((pairs[:, 1] == w.box_geom) & np.isin(pairs[:, 0], w.floor_geoms)).any())

    def _track_landing(self) -> None:
        """Forget the knock once the box has touched the floor (or after KNOCK_SETTLE s): from then
        on nothing is refused, even if the landed box bounces."""
        if self.last_knock is None:
            return
        if self.world.data.time - self.last_knock > KNOCK_SETTLE or self._box_touches_floor():
            self.last_knock = None

    def knocked_box_in_flight(self) -> bool:
        """A knock happened, the box has not touched the floor since, and it is off the belt
        and off the tray: it is falling."""
        self._track_landing()
        if self.last_knock is None or not self.world.has_box:
            return False
        return not (self._box()["box_on_belt"] or self._box_on_tray())

    def apply(self) -> None:
        """Write the active faults' forces (call before every mj_step)."""
        data = self.world.data
        t = data.time
        self._track_landing()
        for b in self._touched:
            data.xfrc_applied[b] = 0.0
        self._touched.clear()
        self.active = [f for f in self.active if f.until > t]
        for f in self.active:
            data.xfrc_applied[f.body, :3] += f.force
            data.xfrc_applied[f.body, 3:] += f.torque
            self._touched.add(f.body)

    def clear(self) -> None:
        self.active.clear()
        self.apply()
