"""Key expressions of the bus, all under `overseer/{cell}/...` (fixed: outside tools use them).

A machine's identity is the `{machine}` segment of a key, never a payload field, so that
access control on key expressions is enough to keep one machine from speaking for another.
"""

from __future__ import annotations

import re

ROOT = "overseer"
_SEGMENT = re.compile(r"^[A-Za-z0-9_\-]+$")


def segment(value: str, what: str = "segment") -> str:
    """Validate one key segment (no wildcards, slashes or empty names)."""
    if not isinstance(value, str) or not _SEGMENT.match(value):
        raise ValueError(f"invalid {what} {value!r}: use letters, digits, '_' or '-'")
    return value


def cell_root(cell: str) -> str:
    return f"{ROOT}/{segment(cell, 'cell')}"


# --- supervisor -------------------------------------------------------------------------
def supervisor_event(cell: str, machine: str = "*") -> str:
    """Queryable: a machine submits a request/report; reply is a Decision."""
    m = machine if machine == "*" else segment(machine, "machine")
    return f"{cell_root(cell)}/supervisor/event/{m}"


def supervisor_state(cell: str) -> str:
    """Queryable + publication on every change: the supervisor's SupervisorState."""
    return f"{cell_root(cell)}/supervisor/state"


def supervisor_log(cell: str) -> str:
    """Publication per accepted event; queryable with `?since=N`."""
    return f"{cell_root(cell)}/supervisor/log"


def supervisor_admin(cell: str) -> str:
    """Queryable for operator actions on the supervisor (reset)."""
    return f"{cell_root(cell)}/supervisor/admin"


def alive(cell: str, service: str = "*") -> str:
    """Liveliness token, one per running service."""
    s = service if service == "*" else segment(service, "service")
    return f"{cell_root(cell)}/alive/{s}"


# --- machines ---------------------------------------------------------------------------
def machine_status(cell: str, machine: str = "*") -> str:
    m = machine if machine == "*" else segment(machine, "machine")
    return f"{cell_root(cell)}/machine/{m}/status"


def machine_command(cell: str, machine: str) -> str:
    return f"{cell_root(cell)}/machine/{segment(machine, 'machine')}/command"


# --- physics world ----------------------------------------------------------------------
def sim_clock(cell: str) -> str:
    return f"{cell_root(cell)}/sim/clock"


def sim_query(cell: str, name: str) -> str:
    """Queryables of the physics service: spawn_box, reset_robot, fault, snapshot."""
    return f"{cell_root(cell)}/sim/{segment(name, 'sim query')}"


def body_cmd(cell: str, robot: str) -> str:
    return f"{cell_root(cell)}/body/{segment(robot, 'robot')}/cmd"


def body_state(cell: str, robot: str) -> str:
    return f"{cell_root(cell)}/body/{segment(robot, 'robot')}/state"


def conveyor_cmd(cell: str, conveyor: str) -> str:
    return f"{cell_root(cell)}/conveyor/{segment(conveyor, 'conveyor')}/cmd"


def conveyor_state(cell: str, conveyor: str) -> str:
    return f"{cell_root(cell)}/conveyor/{segment(conveyor, 'conveyor')}/state"


# --- planner ----------------------------------------------------------------------------
def planner_plan(cell: str) -> str:
    return f"{cell_root(cell)}/planner/plan"


def last_segment(key: str) -> str:
    return str(key).rsplit("/", 1)[-1]
