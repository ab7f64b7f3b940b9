"""Gait phase generator: one clock, a phase offset and a duty factor per leg.

A leg is in stance while its local phase ``(phase - offset) mod 1`` is below the duty
factor and in swing for the rest of the cycle.  Changing the period only changes how
fast the clock runs, so switching between the flat-ground trot and the slower stair
trot is seamless: no leg changes state because of the switch itself.  The clock can be
stopped only at a phase where every leg is in stance (smooth stop).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class GaitPattern:
    name: str
    period: float  # s per cycle
    duty: float  # fraction of the cycle a leg is in stance
    swing_height: float  # m of foot clearance above the higher of lift-off and landing
    max_speed: float  # m/s, the command is clipped to this while the gait runs
    offsets: tuple[float, float, float, float] = (0.0, 0.5, 0.5, 0.0)  # FL FR RL RR: diagonal pairs

    @property
    def stance_time(self) -> float:
        return self.duty * self.period

    @property
    def swing_time(self) -> float:
        return (1.0 - self.duty) * self.period


TROT = GaitPattern("trot", period=0.40, duty=0.70, swing_height=0.06, max_speed=0.6)
STAIR_TROT = GaitPattern("stair_trot", period=0.45, duty=0.64, swing_height=0.08, max_speed=0.3)


class PhaseClock:
    """The gait clock and the per-leg stance/swing schedule derived from it."""

    def __init__(self, pattern: GaitPattern = TROT):
        self.pattern = pattern
        self.phase = 0.0
        self.running = False

    def local(self) -> np.ndarray:
        return np.mod(self.phase - np.asarray(self.pattern.offsets), 1.0)

    def in_stance(self) -> np.ndarray:
        """Boolean per leg (a stopped clock holds every leg in stance)."""
        if not self.running:
            return np.ones(4, dtype=bool)
        return self.local() < self.pattern.duty

    def swing_progress(self) -> np.ndarray:
        """0..1 through the swing per leg (0 for legs in stance)."""
        loc = self.local()
        s = (loc - self.pattern.duty) / (1.0 - self.pattern.duty)
        return np.where(self.running & (loc >= self.pattern.duty), s, 0.0)

    def all_stance_window(self) -> bool:
        return bool(np.all(self.local() < self.pattern.duty))

    def advance(self, dt: float) -> None:
        if self.running:
            self.phase = (self.phase + dt / self.pattern.period) % 1.0
