"""The body command the robot's firmware takes, validated once for every controller.

`BodyCommand` on the wire (services/common/protocol/physics.py) is decoded into this value;
the locomotion controller and the joint-PD fallback both take it, so a command one of them
accepts the other accepts too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

MODES = ("walk", "stand", "lie")
MIN_HEIGHT, MAX_HEIGHT = 0.28, 0.42  # m, range of commanded trunk heights in walk/stand
TRAY_MAX_SPEED = 0.5  # m/s, surface speed limit of the tray's rollers (either direction)


@dataclass(frozen=True)
class BodyCommand:
    """Velocities in the heading frame, trunk height, mode, and the surface speed of the
    tray's rollers (+ carries toward the robot's left; they run only while lying)."""

    vx: float = 0.0
    vy: float = 0.0
    wz: float = 0.0
    height: float | None = None
    mode: str = "stand"
    tray: float = 0.0

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        for name in ("vx", "vy", "wz", "tray"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"{name} must be a finite number, got {value!r}")
        if abs(self.tray) > TRAY_MAX_SPEED:
            raise ValueError(f"tray must be within +-{TRAY_MAX_SPEED} m/s, got {self.tray!r}")
        if self.height is not None:
            if isinstance(self.height, bool) or not isinstance(self.height, (int, float)) \
                    or not MIN_HEIGHT <= self.height <= MAX_HEIGHT:
                raise ValueError(f"height must be None or in [{MIN_HEIGHT}, {MAX_HEIGHT}] m, got {self.height!r}")
