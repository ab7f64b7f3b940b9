"""Following a planned path with velocity commands: pure pursuit, forward or in reverse.

The planner's waypoints carry a yaw; where the robot is meant to back up (the waypoint
yaw points against the path's direction, as when leaving the dock), the tracker drives
in reverse with the same geometry.  Far off the lookahead direction it turns in place
(a quadruped can); near the end it slows down, and it finishes by turning to the goal's
yaw when one is given.  A separate `PoseServo` brings the body to one pose precisely
and slowly (docking).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


def wrap(a: float) -> float:
    """Angle in (-pi, pi]."""
    return (a + math.pi) % (2 * math.pi) - math.pi


@dataclass
class Command:
    vx: float = 0.0
    vy: float = 0.0
    wz: float = 0.0
    done: bool = False
    note: str = ""


@dataclass
class PurePursuit:
    """Track a polyline of (x, y, z, yaw) waypoints."""

    waypoints: list[tuple[float, float, float, float]]
    speed: float = 0.4  # m/s on flat ground
    stair_speed: float = 0.25  # m/s where the path climbs or the body is on stairs
    lookahead: float = 0.45  # m
    goal_tol: float = 0.12  # m
    yaw_tol: float = 0.10  # rad
    final_yaw: float | None = None
    turn_in_place: float = 0.75  # rad: beyond this heading error, turn without walking
    max_wz: float = 0.9
    progress: float = field(default=0.0, init=False)  # arc length of the closest point so far
    phase: str = field(default="track", init=False)  # track | align | done

    def __post_init__(self):
        pts = np.array([(w[0], w[1]) for w in self.waypoints], dtype=float)
        if len(pts) == 0:
            raise ValueError("a path needs at least one waypoint")
        if len(pts) == 1:
            pts = np.vstack([pts, pts])
        self.pts = pts
        self.z = np.array([w[2] for w in self.waypoints] or [0.0], dtype=float)
        self.yaws = np.array([w[3] for w in self.waypoints] or [0.0], dtype=float)
        seg = np.diff(pts, axis=0)
        self.seg_len = np.hypot(seg[:, 0], seg[:, 1])
        self.cum = np.concatenate([[0.0], np.cumsum(self.seg_len)])
        self.length = float(self.cum[-1])
        heading = np.arctan2(seg[:, 1], seg[:, 0])
        # a segment is driven in reverse when the planned yaw at its start points against it
        yaw_at = self.yaws[:len(seg)] if len(self.yaws) >= len(seg) else np.zeros(len(seg))
        self.reverse = np.cos(heading - yaw_at) < -0.3
        self.reverse[self.seg_len < 1e-6] = False

    # -- geometry -----------------------------------------------------------------------
    def _closest(self, x: float, y: float, window: float = 1.5) -> tuple[float, float]:
        """(arc length, distance) of the closest path point within `window` m ahead of progress."""
        best_s, best_d = self.progress, float("inf")
        p = np.array([x, y])
        for i in range(len(self.seg_len)):
            if self.cum[i + 1] < self.progress - 0.05 or self.cum[i] > self.progress + window:
                continue
            a, L = self.pts[i], self.seg_len[i]
            if L < 1e-9:
                u = 0.0
            else:
                u = float(np.clip(np.dot(p - a, self.pts[i + 1] - a) / (L * L), 0.0, 1.0))
            q = a + u * (self.pts[i + 1] - a)
            d = float(np.hypot(*(p - q)))
            s = float(self.cum[i] + u * L)
            if d < best_d - 1e-9:
                best_s, best_d = s, d
        return max(best_s, self.progress), best_d

    def point_at(self, s: float) -> np.ndarray:
        s = min(max(s, 0.0), self.length)
        i = int(np.searchsorted(self.cum, s, side="right") - 1)
        i = min(max(i, 0), len(self.seg_len) - 1)
        L = self.seg_len[i]
        u = 0.0 if L < 1e-9 else (s - self.cum[i]) / L
        return self.pts[i] + u * (self.pts[i + 1] - self.pts[i])

    def _segment(self, s: float) -> int:
        i = int(np.searchsorted(self.cum, s, side="right") - 1)
        return min(max(i, 0), len(self.seg_len) - 1)

    def remaining(self, x: float, y: float) -> float:
        """Path length still to go from the closest point, plus the distance to the path."""
        s, d = self._closest(x, y)
        return self.length - s + d

    def climbs(self, s: float, span: float = 0.6) -> bool:
        """The path changes height within `span` m ahead (stairs)."""
        i0, i1 = self._segment(s), self._segment(s + span) + 1
        zs = self.z[i0:i1 + 1] if len(self.z) > i0 else self.z
        return bool(len(zs) and float(zs.max() - zs.min()) > 0.05)

    # -- control ------------------------------------------------------------------------
    def command(self, x: float, y: float, yaw: float, on_stairs: bool = False) -> Command:
        if self.phase == "done":
            return Command(done=True, note="arrived")
        end = self.pts[-1]
        to_end = float(np.hypot(end[0] - x, end[1] - y))
        s, d = self._closest(x, y)
        self.progress = s
        if self.phase == "track" and to_end < self.goal_tol and self.length - s < self.goal_tol + 0.3:
            self.phase = "align"
        if self.phase == "align":
            if self.final_yaw is None:
                self.phase = "done"
                return Command(done=True, note="arrived")
            err = wrap(self.final_yaw - yaw)
            if abs(err) < self.yaw_tol:
                self.phase = "done"
                return Command(done=True, note="arrived and aligned")
            return Command(wz=float(np.clip(1.5 * err, -0.6, 0.6)), note=f"turning to the goal's yaw ({err:+.2f} rad)")
        reverse = bool(self.reverse[self._segment(s)])
        heading = wrap(yaw + math.pi) if reverse else yaw
        target = self.point_at(s + self.lookahead)
        if self.length - s < self.lookahead:  # past the last lookahead: aim at the end itself
            target = end
        dx, dy = target[0] - x, target[1] - y
        c, si = math.cos(heading), math.sin(heading)
        lx, ly = c * dx + si * dy, -si * dx + c * dy
        alpha = math.atan2(ly, lx)
        dist = max(math.hypot(lx, ly), 1e-3)
        v = self.stair_speed if (on_stairs or self.climbs(s)) else self.speed
        v = min(v, 0.6 * to_end + 0.08)  # slow down for the end
        if abs(alpha) > self.turn_in_place:
            wz = float(np.clip(1.6 * alpha, -self.max_wz, self.max_wz))
            return Command(wz=wz, note=f"turning in place ({alpha:+.2f} rad)")
        v *= 1.0 - 0.6 * abs(alpha) / self.turn_in_place
        wz = float(np.clip(v * 2.0 * math.sin(alpha) / dist, -self.max_wz, self.max_wz))
        vx = -v if reverse else v
        return Command(vx=vx, wz=wz, note=f"{'reversing' if reverse else 'walking'}: {self.length - s:.2f} m to go, "
                                          f"{d:.2f} m off the path")


@dataclass
class PoseServo:
    """Bring the body to (x, y, yaw) slowly with vx, vy and wz (docking)."""

    x: float
    y: float
    yaw: float
    speed: float = 0.12
    tol: float = 0.025
    yaw_tol: float = 0.04
    gain: float = 1.2

    def error(self, x: float, y: float, yaw: float) -> tuple[float, float, float]:
        """(forward, left, yaw) error in the body frame."""
        dx, dy = self.x - x, self.y - y
        c, s = math.cos(yaw), math.sin(yaw)
        return c * dx + s * dy, -s * dx + c * dy, wrap(self.yaw - yaw)

    def command(self, x: float, y: float, yaw: float) -> Command:
        ex, ey, eyaw = self.error(x, y, yaw)
        if abs(ex) < self.tol and abs(ey) < self.tol and abs(eyaw) < self.yaw_tol:
            return Command(done=True, note="in the pose")
        vx, vy = self.gain * ex, self.gain * ey
        n = math.hypot(vx, vy)
        if n > self.speed:
            vx, vy = vx * self.speed / n, vy * self.speed / n
        wz = float(np.clip(1.5 * eyaw, -0.4, 0.4))
        return Command(vx=vx, vy=vy, wz=wz, note=f"approaching: {math.hypot(ex, ey):.3f} m, {eyaw:+.3f} rad to go")
