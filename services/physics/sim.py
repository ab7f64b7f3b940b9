"""One stepping simulation of the cell: world + robot body + conveyor + fault injector.

Not thread-safe by design: the service calls every method from its single simulation
thread (bus callbacks only queue requests).
"""

from __future__ import annotations

import mujoco

from .body import RobotBody
from .conveyor import Conveyor
from .faults import FaultInjector
from .world import World, build_world


class Simulation:
    def __init__(self, world: World | None = None, cell: str = "paper", controller: str = "auto",
                 conveyor_id: str = "belt"):
        self.world = world or build_world(cell)
        self.model, self.data = self.world.model, self.world.data
        self.body = RobotBody(self.world, controller=controller)
        self.conveyor = Conveyor(self.world, conveyor_id)
        self.faults = FaultInjector(self.world, box_state=self.conveyor.box_state)
        self._snap = None
        start = self.world.places["robot_start"]
        self.body.reset(*start.xy(), start.yaw)

    @property
    def time(self) -> float:
        return float(self.data.time)

    @property
    def dt(self) -> float:
        return float(self.model.opt.timestep)

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self.body.step()
            self.conveyor.step()
            self.faults.apply()
            mujoco.mj_step(self.model, self.data)

    def run(self, seconds: float, until=None, every: float = 0.05) -> bool:
        """Step `seconds` of sim time; with `until` (a predicate), stop early when it holds
        (checked every `every` s) and return whether it did."""
        n_check = max(1, int(round(every / self.dt)))
        steps = int(round(seconds / self.dt))
        done = 0
        while done < steps:
            k = min(n_check, steps - done)
            self.step(k)
            done += k
            if until is not None and until():
                return True
        return until is None

    # ------------------------------------------------------------- requests
    def place_robot(self, site: str, mode: str = "stand") -> None:
        """Reset the robot standing at a named site (tests, operators); then command `mode`."""
        place = self.world.places[site]
        self.body.reset(*place.xy(), place.yaw)
        self.body.set_command(mode=mode)

    def reset_robot(self, site: str | None = None) -> None:
        self.faults.active = [f for f in self.faults.active if f.kind != "push_robot"]
        if site is None:
            self.body.reset()
        else:
            self.place_robot(site)

    def snapshot(self, camera: str = "overview", width: int = 1280, height: int = 800) -> bytes:
        from .snapshot import Snapshotter

        if self._snap is None:
            self._snap = Snapshotter(self.model, width, height)
        return self._snap.render(self.data, camera, width, height)

    def close(self) -> None:
        if self._snap is not None:
            self._snap.close()
            self._snap = None
