"""The services of a cell as the bring-up starts them: command line, liveliness name, order.

One table, so `overseer up`, `overseer chaos` and docker/compose.yaml agree on what a cell
is.  A service whose CLI module is not in the tree yet is reported as unavailable instead
of being started (the bring-up runs with what exists and says what is missing).
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass, field


@dataclass(frozen=True)
class ServiceSpec:
    """One service process: `overseer <argv...>`, ready when `alive/<alive>` is declared."""

    name: str
    argv: tuple[str, ...]
    module: str
    alive: str | None = None  # liveliness service name; None: ready when its port accepts
    needed_for_delivery: bool = True
    takes_bus: bool = True  # gets --connect and --cell
    extra_env: dict[str, str] = field(default_factory=dict)

    def available(self) -> bool:
        try:
            return importlib.util.find_spec(self.module) is not None
        except (ImportError, ValueError):
            return False


#: start order; stopped in reverse (machines first, router last)
ORDER = ("router", "supervisor", "physics", "planner", "conveyor", "first_task", "second_task", "dashboard")
MACHINES = ("first_task", "conveyor", "second_task")


def cell_services(cell: str, *, endpoint: str, journal: str, rate: str = "1", model: str | None = None,
                  dashboard_port: int = 8080) -> dict[str, ServiceSpec]:
    """The services of `cell`, in start order, with their full command lines."""
    specs = [
        ServiceSpec("router", ("router", "--listen", endpoint), "services.common.router_cli", alive=None,
                    takes_bus=False),
        ServiceSpec("supervisor", ("supervisor", "--model", model or cell, "--journal", journal),
                    "services.supervisor.cli", alive="supervisor"),
        ServiceSpec("physics", ("physics", "--rate", str(rate)), "services.physics.cli", alive="physics"),
        ServiceSpec("planner", ("planner",), "services.planner.cli", alive="planner"),
        ServiceSpec("conveyor", ("conveyor",), "services.conveyor.cli", alive="conveyor"),
        ServiceSpec("first_task", ("robot", "--task", "first"), "services.robot.cli", alive="first_task"),
        ServiceSpec("second_task", ("robot", "--task", "second"), "services.robot.cli", alive="second_task"),
        ServiceSpec("dashboard", ("dashboard", "--port", str(dashboard_port)), "services.dashboard.cli",
                    alive="dashboard",
                    needed_for_delivery=False),
    ]
    out = {}
    for s in specs:
        argv = s.argv
        if s.takes_bus:
            argv = (*argv, "--cell", cell, "--connect", endpoint)
        out[s.name] = ServiceSpec(s.name, argv, s.module, s.alive, s.needed_for_delivery, s.takes_bus,
                                  s.extra_env)
    return out


def select(specs: dict[str, ServiceSpec], names: list[str] | None) -> tuple[list[ServiceSpec], list[str]]:
    """(services to start, names that are unavailable).  `names=None`: every available one.

    The router is always started.  An explicitly named service that does not exist is a
    ValueError (a typo must not silently start less).
    """
    if names:
        unknown = [n for n in names if n not in specs]
        if unknown:
            raise ValueError(f"unknown service(s) {', '.join(unknown)}; known: {', '.join(specs)}")
        wanted = ["router", *[n for n in ORDER if n in names and n != "router"]]
    else:
        wanted = list(specs)
    chosen, missing = [], []
    for n in wanted:
        s = specs[n]
        if s.available():
            chosen.append(s)
        elif names or s.needed_for_delivery:
            missing.append(n)
    return chosen, missing
