"""Swing-foot trajectories that clear the terrain between lift-off and landing.

The foot first rises almost vertically, travels at the apex height, then descends onto
its landing point: horizontal progress lags the vertical one, so a foot stepping up a
stair clears the riser's edge before moving over it.  The apex is ``clearance`` above
the higher of lift-off and landing (the terrain in between is included by the caller
through ``obstacle_z``).
"""

from __future__ import annotations

import numpy as np


def _smooth(u: float) -> float:
    """Quintic smoothstep: 0 -> 1 with zero velocity and acceleration at both ends."""
    u = min(max(u, 0.0), 1.0)
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))


def swing_point(start: np.ndarray, end: np.ndarray, s: float, clearance: float,
                obstacle_z: float | None = None) -> np.ndarray:
    """Foot position at swing progress s in [0, 1] from `start` to `end` (world frame)."""
    apex = max(start[2], end[2]) + clearance
    if obstacle_z is not None:
        apex = max(apex, obstacle_z + clearance)
    horizontal = _smooth((s - 0.15) / 0.65)
    if s < 0.45:
        z = start[2] + (apex - start[2]) * _smooth(s / 0.45)
    else:
        z = apex + (end[2] - apex) * _smooth((s - 0.45) / 0.55)
    p = start + (end - start) * horizontal
    p[2] = z
    return p
