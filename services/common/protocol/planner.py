"""Messages of the path planner: a plan request and its reply (queryable `planner/plan`).

Start and goal are either a pose on the floor plan (x, y in the world frame, metres; yaw
in radians, optional) or the name of a site of the world file (`robot_start`,
`first_goal`, `dock`, `second_goal`, ...), whose heading is then used as the yaw.  A yaw
left out lets the planner pick any yaw at which the robot's footprint fits.
"""

from __future__ import annotations

from typing import ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field

from services.common.wire import Message

#: failure codes of a PlanReply (machine-readable; `reason` is "code: detail")
PLAN_CODES = {
    "bad_request": "undecodable bytes, schema violation, unsupported version or payload over 64 KiB",
    "unknown_site": "start or goal names a site the world file does not have",
    "bad_budget": "budget_s is not a positive number of seconds",
    "start_outside_map": "the start is outside the map's extent",
    "goal_outside_map": "the goal is outside the map's extent",
    "start_in_obstacle": "the robot's footprint at the start overlaps a wall, an edge or a drop",
    "goal_in_obstacle": "the robot's footprint at the goal overlaps a wall, an edge or a drop at every yaw",
    "unreachable": "the goal's free region is not connected to the start's",
    "timeout": "no path found within the time budget",
    "busy": "too many plan requests are waiting; ask again later",
    "internal": "a planner fault; please report",
}

PlanCode = Literal["", "bad_request", "unknown_site", "bad_budget", "start_outside_map", "goal_outside_map",
                   "start_in_obstacle", "goal_in_obstacle", "unreachable", "timeout", "busy", "internal"]


class Pose2(BaseModel):
    """A robot pose on the floor plan; yaw None = any."""

    model_config = ConfigDict(extra="forbid", strict=True)  # a `true` or "1" is no coordinate

    x: float = Field(allow_inf_nan=False, description="m, world frame")
    y: float = Field(allow_inf_nan=False, description="m, world frame")
    yaw: float | None = Field(default=None, allow_inf_nan=False, description="rad; None = any yaw")


class PlanRequest(Message):
    """Plan a path for the robot's footprint from `start` to `goal` within `budget_s`."""

    KEY: ClassVar[str] = "overseer/{cell}/planner/plan"
    model_config = ConfigDict(strict=True)  # wrong types are refused, never converted

    start: Pose2 | str = Field(description="a pose, or the name of a site of the world")
    goal: Pose2 | str = Field(description="a pose, or the name of a site of the world")
    budget_s: float = Field(default=2.0, allow_inf_nan=False, le=30.0,
                            description="planning time budget, seconds (> 0, at most 30)")
    start_tolerance: float = Field(
        default=0.0, ge=0.0, le=0.5, allow_inf_nan=False,
        description="m; if the footprint at start does not fit (a robot that drifted against the belt "
                    "while docking), plan from the nearest free pose within this distance instead; the "
                    "path still begins at start, and its first motion is not checked (see start_offset)")


class Waypoint(BaseModel):
    """One pose along the path: position on the surface and heading."""

    model_config = ConfigDict(extra="forbid")

    x: float
    y: float
    z: float = Field(description="surface height under (x, y), m (floor 0, second floor > 0)")
    yaw: float = Field(description="rad, in (-pi, pi]")


class PlanReply(Message):
    """The answer to a PlanRequest."""

    KEY: ClassVar[str] = "overseer/{cell}/planner/plan"

    ok: bool
    waypoints: list[Waypoint] = Field(default_factory=list,
                                      description="from start to goal, at most ~0.2 m apart")
    length: float = Field(default=0.0, description="planar (x, y) path length, m")
    code: PlanCode = Field(default="", description="failure code, see PLAN_CODES; empty when ok")
    reason: str = Field(default="", description="'code: detail' when not ok; empty when ok")
    plan_s: float = Field(default=0.0, description="time the planner spent on this request, s")
    start_offset: float = Field(default=0.0, description="m from start to the free pose the checked path "
                                "begins at (non-zero only with start_tolerance); the first motion covers it")


MESSAGES = [PlanRequest, PlanReply]
