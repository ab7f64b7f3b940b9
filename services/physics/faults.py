"""Physical faults, injected only on request: a push on the robot's trunk, a knock on the box.

Each fault is an external force (and torque) on one body for a short time, applied
through `data.xfrc_applied` before each step; the consequences (a fall, a box on the
floor) are left to the physics and detected like any other.

A knock needs a box on the belt (refused otherwise, with where the box is): it is the
paper's "box dropped" failure of the belt, not a way to throw a box off the robot's tray.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .world import World

#: defaults that reliably topple the standing robot / clear the box off the belt
PUSH_FORCE = 450.0  # N, sideways on the trunk
PUSH_DURATION = 0.2  # s
PUSH_HEIGHT = 0.15  # m above the trunk centre where the push acts (adds a tipping torque)
KNOCK_FORCE = 30.0  # N, across the belt, into the room
KNOCK_DURATION = 0.15  # s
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
    def __init__(self, world: World, box_state: Callable[[], dict] | None = None):
        self.world = world
        self.active: list[ActiveFault] = []
        self._touched: set[int] = set()
        #: where the box is, from the conveyor's sensing (`Conveyor.box_state`); None: not checked
        self.box_state = box_state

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
            st = self.box_state() if self.box_state is not None else None
            if st is not None and not st.get("box_on_belt"):
                where = ("on the floor" if st.get("box_on_floor") else "on the robot's tray" if st.get("box_touches_robot")
                         else "off the belt")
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
        return fault

    def apply(self) -> None:
        """Write the active faults' forces (call before every mj_step)."""
        data = self.world.data
        t = data.time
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
