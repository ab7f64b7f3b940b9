"""Messages of the physics world service (the simulated robot body, conveyor and cell).

These are the interface a real robot's high-level controller and a real conveyor would
offer, so the machine services cannot tell the simulation from hardware.

Query replies: success is a normal reply (`SimReply`, or raw PNG bytes for a snapshot);
any refusal (undecodable payload, schema violation, impossible request) is an error reply
(`query.reply_err`) whose payload is a `SimReply` with `ok=False` and the reason.
"""

from __future__ import annotations

from typing import ClassVar, Literal, Optional

from pydantic import ConfigDict, Field

from services.common.wire import Message

Mode = Literal["walk", "stand", "lie"]
Floor = Literal["first", "stairs", "second"]
#: the state publications: every float finite (a NaN pose or time would stall the machines'
#: timers and trackers; a subscriber refuses it at decoding, with the field's name)
FINITE = ConfigDict(allow_inf_nan=False)
#: commands and requests: a value of the wrong type is refused, never converted (a `true` is
#: no force in newtons, a "0.3" no speed): the peer that sent it has a bug to hear about
STRICT = ConfigDict(strict=True)


class SimClock(Message):
    """Simulation time; every service that needs time in the cell uses this one."""

    KEY: ClassVar[str] = "overseer/{cell}/sim/clock"
    model_config = FINITE
    t: float
    rate: float = Field(description="achieved speed relative to real time over the last second")


class BodyCommand(Message):
    """Velocity command in the robot's heading frame, as a real quadruped's high-level API takes."""

    KEY: ClassVar[str] = "overseer/{cell}/body/{robot}/cmd"
    model_config = STRICT
    vx: float = Field(0.0, allow_inf_nan=False, ge=-1.0, le=1.0, description="forward speed, m/s")
    vy: float = Field(0.0, allow_inf_nan=False, ge=-0.5, le=0.5, description="sideways speed (left +), m/s")
    wz: float = Field(0.0, allow_inf_nan=False, ge=-1.5, le=1.5, description="yaw rate, rad/s")
    height: Optional[float] = Field(None, allow_inf_nan=False, ge=0.28, le=0.42, description="trunk height above ground, m; None = default")
    mode: Mode = "stand"
    tray: float = Field(0.0, allow_inf_nan=False, ge=-0.5, le=0.5,
                        description="surface speed of the tray's powered rollers, m/s (+ carries toward the "
                                    "robot's left); they run only while lying (docked)")


class BodyState(Message):
    """The robot's detected state (never declared by its controller)."""

    KEY: ClassVar[str] = "overseer/{cell}/body/{robot}/state"
    model_config = FINITE
    t: float
    x: float
    y: float
    z: float
    roll: float
    pitch: float
    yaw: float
    vx: float = Field(description="heading-frame forward velocity, m/s")
    vy: float
    vz: float
    wz: float
    height: float = Field(description="trunk centre above the static surface under it, m")
    tray_z: float = Field(description="tray top height (world z), m")
    fallen: bool
    mode: Mode
    tray: float = Field(0.0, description="tray roller speed in effect, m/s (0 unless lying)")
    box_on_tray: bool
    floor: Floor
    controller: str = Field(description="'locomotion' (the walking firmware) or 'pd' (stand/lie only)")


class ConveyorCommand(Message):
    KEY: ClassVar[str] = "overseer/{cell}/conveyor/{conveyor}/cmd"
    model_config = STRICT
    speed: float = Field(allow_inf_nan=False, ge=-0.5, le=0.5, description="belt surface speed, m/s (+ toward the discharge end)")


class ConveyorState(Message):
    """Belt speed and the box, as the conveyor's sensors would report them."""

    KEY: ClassVar[str] = "overseer/{cell}/conveyor/{conveyor}/state"
    model_config = FINITE
    t: float
    speed: float = Field(description="commanded belt speed, m/s")
    measured_speed: float = Field(description="mean roller surface speed, m/s")
    box_present: bool
    box_x: float = 0.0
    box_y: float = 0.0
    box_z: float = 0.0
    box_quat: list[float] = Field(default_factory=lambda: [1.0, 0.0, 0.0, 0.0], min_length=4, max_length=4,
                                  description="w, x, y, z")
    box_speed: float = 0.0
    box_on_belt: bool = False
    box_at_end: bool = False
    box_on_tray: bool = False
    box_on_floor: bool = False
    box_touches_robot: bool = False


class SpawnBoxRequest(Message):
    """A new box at the `box_spawn` site on the belt (the old one is removed)."""

    KEY: ClassVar[str] = "overseer/{cell}/sim/spawn_box"
    model_config = STRICT


class ResetRobotRequest(Message):
    """Stand the robot up again: where it is, or at a named site of the world."""

    KEY: ClassVar[str] = "overseer/{cell}/sim/reset_robot"
    model_config = STRICT
    site: Optional[str] = Field(None, max_length=64)


class FaultRequest(Message):
    """Inject a physical fault: a push on the robot's trunk or a knock on the box."""

    KEY: ClassVar[str] = "overseer/{cell}/sim/fault"
    model_config = STRICT
    kind: Literal["push_robot", "knock_box"]
    force: Optional[float] = Field(None, allow_inf_nan=False, gt=0.0, le=2000.0, description="N; default per kind")
    direction: Optional[float] = Field(None, allow_inf_nan=False, description="world heading of the force, rad; default per kind")
    duration: Optional[float] = Field(None, allow_inf_nan=False, gt=0.0, le=2.0, description="s; default per kind")


class SnapshotRequest(Message):
    """A PNG from one of the world's cameras; the reply payload is the PNG itself."""

    KEY: ClassVar[str] = "overseer/{cell}/sim/snapshot"
    model_config = STRICT
    camera: str = Field("overview", max_length=64)
    width: int = Field(960, ge=16, le=1600)
    height: int = Field(600, ge=16, le=1000)


class SimReply(Message):
    """Reply to spawn_box / reset_robot / fault, and the payload of every error reply."""

    ok: bool
    reason: str = ""
    t: float = 0.0
