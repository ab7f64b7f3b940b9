"""The quadruped's on-board locomotion controller ("firmware").

It reads the robot's state from MuJoCo (trunk pose and velocity, joint angles, foot
positions; what a real robot gets from its IMU and leg odometry), and writes joint
position targets to the robot's 12 position servos (``data.ctrl`` only).  The robot
stands and walks through its foot contacts alone: nothing here writes the trunk's pose
or velocity or applies external forces (``reset_pose`` is the one exception, for the
operator's pick-up of a fallen robot, never called while walking).

Structure, per control tick (every 5 ms of simulation time; ``step()`` is meant to be
called before every ``mj_step`` and returns at once between ticks):

* command filtering: the commanded velocity is approached with bounded acceleration
  (smooth start and stop), height with bounded speed; from lying the robot stands up
  before it walks, and it stops stepping before it crouches to lie;
* gait (`gait`): a trot on flat ground (0.40 s, duty 0.70); a slower trot on stairs
  (0.45 s, duty 0.64, 8 cm swing clearance, at most 0.3 m/s), chosen when the terrain
  under the feet or 0.45-0.6 m ahead differs by more than 3.5 cm; the clock stops only
  at a phase with all four feet down, one gait period after the robot has come to rest;
  a standing robot shoved faster than CATCH_SPEED starts stepping to catch itself;
* body reference: a desired trunk pose that integrates the commanded velocity (kept
  within BODY_LEASH of the measured pose), at the commanded height above the terrain
  under the feet, pitched with the slope between front and rear footholds, level in roll;
* stance legs: each keeps its foot where it touched down; the leg's target is that point
  expressed in the *desired* trunk frame, so the stance legs move the body toward its
  reference pose (position, height and attitude control through the contacts);
* swing legs (`swing`): lift-off point to a Raibert foothold (hip position at touchdown +
  half a stance of the commanded velocity + a velocity-error correction), moved to a
  flat spot at least 5 cm from step edges by ray casts (`terrain.HeightMap`, static
  building only), over a trajectory whose apex clears the terrain in between; replanned
  once at 30 % of the swing;
* inverse kinematics with Pinocchio (`kinematics.LegKinematics`, from the same MJCF),
  plus a stance-force feed-forward (J^T f with the weight shared by the stance feet)
  folded into the servo targets as ``q + tau / kp``;
* falls are detected (|roll| or |pitch| > 0.5 rad, or the trunk centre < 0.12 m above the
  surface under it); a fallen robot tucks its legs in and waits for ``reset_pose``.

Interface (used by the physics service)::

    from services.physics.locomotion import LocomotionController, BodyCommand
    ctl = LocomotionController(model, data, prefix="")  # prefix of the attached robot's names
    ctl.set_command(BodyCommand(vx=0.3, vy=0.0, wz=0.0, height=None, mode="walk"))
    ctl.step()        # before every mj_step (ticks at 200 Hz of sim time); writes data.ctrl only
    ctl.state()       # dict: x, y, z, yaw, vx, vy, wz (twist in the heading frame), roll, pitch,
                      #       height (above the surface below), tray_z, fallen, mode,
                      #       gait ("trot" | "stair_trot" | "none" when not stepping), phase
    ctl.reset_pose(data, x=0, y=0, yaw=0)  # only for the service's reset_robot: stand it up there
                      # (optional ground=z if the floor below the trunk is not the target floor)

``BodyCommand.vx/vy`` are in the robot's heading frame (m/s, |v| capped at 0.6, 0.3 on
stairs), ``wz`` in rad/s (capped at 1.0), ``height`` is the trunk centre above the
ground (m, 0.28-0.42; None = STAND_HEIGHT 0.38); ``mode`` is one of walk | stand | lie.
``lie`` lowers the trunk to LIE_HEIGHT so that the tray's top is at DOCK_TRAY_HEIGHT
(0.26 m) above the ground: the conveyor belt's end is built relative to it.  Bad
commands raise ValueError when the BodyCommand is built and change nothing.
"""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np

from ..command import MAX_HEIGHT, MIN_HEIGHT, BodyCommand
from .gait import STAIR_TROT, TROT, GaitPattern, PhaseClock
from .kinematics import JOINTS, LEGS, ROBOT_XML, LegKinematics
from .swing import swing_point
from .terrain import HeightMap

STAND_HEIGHT = 0.38  # m, trunk centre above the ground when standing
TRAY_ABOVE_TRUNK = 0.06  # m, tray top surface above the trunk centre (quadruped.xml)
DOCK_TRAY_HEIGHT = 0.26  # m, tray top above the ground in the docking (lie) posture
LIE_HEIGHT = DOCK_TRAY_HEIGHT - TRAY_ABOVE_TRUNK  # m, trunk centre when lying
FALL_ANGLE = 0.5  # rad, |roll| or |pitch| beyond this is a fall
FALL_HEIGHT = 0.12  # m, trunk centre closer than this to the ground is a fall
CONTROL_PERIOD = 0.005  # s of simulation time between control ticks

MAX_ACCEL = 0.6  # m/s^2
MAX_YAW_ACCEL = 1.5  # rad/s^2
MAX_YAW_RATE = 1.0  # rad/s
HEIGHT_RATE = 0.12  # m/s
BODY_LEASH = 0.02  # m, max distance of the body reference from the measured trunk
YAW_LEASH = 0.15  # rad
RAIBERT_GAIN = 0.22  # s, foothold shift per m/s of velocity error
VEL_FILTER = 0.02  # s, time constant of the measured-velocity filter (foothold feedback)
LANDING_PRESS = 0.01  # m, swing ends this far below the surface so the foot lands firmly
CATCH_SPEED = 0.12  # m/s of unintended trunk speed that makes a standing robot step
ROUGH = 0.035  # m, terrain height spread that selects the stair gait
NOMINAL_FEET = np.array([[0.24, 0.134], [0.24, -0.134], [-0.24, 0.134], [-0.24, -0.134]])
FOLDED = np.array([0.0, 1.2, -2.5])  # joint targets after a fall (limbs tucked in)


def _rz(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _ry(pitch: float) -> np.ndarray:
    c, s = math.cos(pitch), math.sin(pitch)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _approach(value: float, target: float, step: float) -> float:
    return value + min(max(target - value, -step), step)


class LocomotionController:
    """Gait, foothold, body and leg control of one quadruped in a MuJoCo world."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, prefix: str = "",
                 robot_xml: str | Path = ROBOT_XML, control_period: float = CONTROL_PERIOD):
        self.model, self.data, self.prefix = model, data, prefix
        self.control_period = float(control_period)

        def need(kind, name):
            try:
                return getattr(model, kind)(prefix + name).id
            except KeyError:
                raise ValueError(f"robot element {kind} {prefix + name!r} not in the model "
                                 f"(wrong prefix {prefix!r}?)") from None

        self.trunk = need("body", "trunk")
        root = need("joint", "root")
        self.qadr = int(model.jnt_qposadr[root])
        self.dadr = int(model.jnt_dofadr[root])
        self.act = np.zeros((4, 3), dtype=int)
        self.jq = np.zeros((4, 3), dtype=int)
        for i, leg in enumerate(LEGS):
            for j, joint in enumerate(JOINTS):
                a = need("actuator", f"{leg}_{joint}_motor")
                jid = need("joint", f"{leg}_{joint}_joint")
                if model.actuator_trnid[a, 0] != jid:
                    raise ValueError(f"actuator {prefix}{leg}_{joint}_motor does not drive {prefix}{leg}_{joint}_joint")
                self.act[i, j] = a
                self.jq[i, j] = model.jnt_qposadr[jid]
        self.feet_geoms = np.array([need("geom", f"{leg}_foot") for leg in LEGS])
        self.foot_radius = float(model.geom_size[self.feet_geoms[0], 0])
        self.kp = model.actuator_gainprm[self.act, 0]
        self.ctrl_lo = model.actuator_ctrlrange[self.act, 0]
        self.ctrl_hi = model.actuator_ctrlrange[self.act, 1]
        self.kin = LegKinematics(robot_xml)
        self.mass = self.kin.total_mass
        self.terrain = HeightMap(model, data)
        self.command = BodyCommand(mode="stand")
        self._reset_internal()

    # ----------------------------------------------------------------- interface
    def set_command(self, command: BodyCommand) -> None:
        if not isinstance(command, BodyCommand):
            raise TypeError(f"expected a BodyCommand, got {type(command).__name__}")
        self.command = command

    def step(self) -> None:
        """Run a control tick if one is due (call before every mj_step)."""
        now = self.data.time
        if now + 1e-9 < self._next_tick:
            if self._next_tick - now <= 2.0 * self.control_period:
                return
            self._reset_internal()  # the simulation was reset to an earlier time
        dt = self.control_period if self._last_tick is None else min(max(now - self._last_tick, 0.0), 0.05)
        self._last_tick = now
        self._next_tick = max(self._next_tick + self.control_period, now + 0.5 * self.control_period)
        self._update(dt)

    def state(self) -> dict:
        pos, rot = self._pose()
        yaw, pitch, roll = self._euler(rot)
        vel = self.data.qvel[self.dadr:self.dadr + 3]
        c, s = math.cos(yaw), math.sin(yaw)
        ground = self.terrain.height(pos[0], pos[1], pos[2])
        return {
            "x": float(pos[0]), "y": float(pos[1]), "z": float(pos[2]), "yaw": yaw,
            "vx": float(c * vel[0] + s * vel[1]), "vy": float(-s * vel[0] + c * vel[1]),
            "wz": float((rot @ self.data.qvel[self.dadr + 3:self.dadr + 6])[2]),
            "roll": roll, "pitch": pitch,
            "height": float(pos[2] - ground),
            "tray_z": float(pos[2] + rot[2, 2] * TRAY_ABOVE_TRUNK),
            "fallen": bool(self.fallen or self._fall_now(pos, rot)),
            "mode": self.command.mode,
            "gait": self.clock.pattern.name if self.clock.running else "none",
            "phase": float(self.clock.phase),
        }

    def reset_pose(self, data: mujoco.MjData | None = None, x: float | None = None,
                   y: float | None = None, yaw: float | None = None,
                   ground: float | None = None) -> None:
        """Place the robot standing at (x, y, yaw) (default: where it is) on the building's
        floor below its trunk, or on `ground` (m) if given: the operator picking up a fallen
        robot.  Not used for walking.  Resets the command to `stand`."""
        data = self.data if data is None else data
        pos, rot = self._pose()
        x = float(pos[0]) if x is None else float(x)
        y = float(pos[1]) if y is None else float(y)
        yaw = self._euler(rot)[0] if yaw is None else float(yaw)
        stand = self.stand_joints()
        if ground is None:
            ground = self.terrain.height(x, y, pos[2] + 0.3)
        feet_z = -self.kin.feet(stand)[:, 2].mean() + self.foot_radius
        q = data.qpos
        q[self.qadr:self.qadr + 3] = (x, y, ground + feet_z + 0.005)
        q[self.qadr + 3:self.qadr + 7] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        q[self.jq.ravel()] = stand.ravel()
        data.qvel[self.dadr:self.dadr + 6] = 0.0
        for i in range(4):
            for j in range(3):
                data.qvel[self.model.jnt_dofadr[self.model.actuator_trnid[self.act[i, j], 0]]] = 0.0
        data.ctrl[self.act.ravel()] = stand.ravel()
        mujoco.mj_forward(self.model, data)
        self.command = BodyCommand(mode="stand")
        self._reset_internal()

    def stand_joints(self, height: float = STAND_HEIGHT) -> np.ndarray:
        """Joint angles (4 x 3) with the feet under the hips, trunk `height` above ground."""
        targets = np.column_stack([NOMINAL_FEET, np.full(4, -(height - self.foot_radius))])
        q, _, _ = self.kin.solve(targets, np.tile([0.0, 0.8, -1.5], (4, 1)), iterations=30, tol=1e-6)
        return q

    # ----------------------------------------------------------------- internals
    def _pose(self):
        return self.data.xpos[self.trunk], self.data.xmat[self.trunk].reshape(3, 3)

    @staticmethod
    def _euler(rot):
        yaw = math.atan2(rot[1, 0], rot[0, 0])
        pitch = -math.asin(max(-1.0, min(1.0, rot[2, 0])))
        roll = math.atan2(rot[2, 1], rot[2, 2])
        return yaw, pitch, roll

    def _fall_now(self, pos, rot) -> bool:
        _, pitch, roll = self._euler(rot)
        if abs(roll) > FALL_ANGLE or abs(pitch) > FALL_ANGLE:
            return True
        return pos[2] - self.terrain.height(pos[0], pos[1], pos[2]) < FALL_HEIGHT

    def _reset_internal(self) -> None:
        mujoco.mj_kinematics(self.model, self.data)
        pos, rot = self._pose()
        yaw, _, _ = self._euler(rot)
        feet = self.data.geom_xpos[self.feet_geoms].copy()
        self.anchor = feet.copy()
        self.ground = np.array([self.terrain.height(f[0], f[1], f[2] + 0.3) for f in feet])
        self.anchor[:, 2] = np.minimum(self.anchor[:, 2], self.ground + self.foot_radius)
        self.swing_start = feet.copy()
        self.swing_target = feet.copy()
        self.swing_apex = self.ground.copy()
        self.replanned = np.zeros(4, dtype=bool)
        self.ground_ref = float(self.ground.mean())
        self.pitch_ref = 0.0
        self.h_ref = float(np.clip(pos[2] - self.ground_ref, LIE_HEIGHT - 0.05, MAX_HEIGHT))
        self.body_xy = pos[:2].copy()
        self.yaw_ref = yaw
        self.v_ref = np.zeros(2)
        self.vel_f = self.data.qvel[self.dadr:self.dadr + 2].copy()
        self.wz_ref = 0.0
        self.q_prev = self.data.qpos[self.jq].copy()
        self.clock = PhaseClock(TROT)
        self.was_stance = np.ones(4, dtype=bool)
        self.idle = 0.0
        self.rough_timer = 0.0
        self.fallen = False
        self._next_tick = self.data.time
        self._last_tick = None

    def _select_gait(self, pos, yaw, dt) -> GaitPattern:
        """Stair gait when the ground under the feet or just ahead is uneven."""
        c, s = math.cos(yaw), math.sin(yaw)
        ahead = [self.terrain.height(pos[0] + c * d, pos[1] + s * d, pos[2]) for d in (0.45, 0.6)]
        heights = np.concatenate([self.ground, ahead])
        if heights.max() - heights.min() > ROUGH:
            self.rough_timer = 1.5
        else:
            self.rough_timer = max(0.0, self.rough_timer - dt)
        return STAIR_TROT if self.rough_timer > 0.0 else TROT

    def _plan_swing(self, i: int, s: float, pos, yaw_rot, vel_xy, pattern: GaitPattern) -> None:
        """Landing point (world) of leg i's swing and the apex height on the way."""
        t_rem = (1.0 - s) * pattern.swing_time
        yaw_td = self.yaw_ref + self.wz_ref * (t_rem + 0.5 * pattern.stance_time)
        v_world = yaw_rot[:2, :2] @ self.v_ref
        body_td = pos[:2] + v_world * t_rem
        c, sn = math.cos(yaw_td), math.sin(yaw_td)
        nx, ny = NOMINAL_FEET[i]
        land = body_td + np.array([c * nx - sn * ny, sn * nx + c * ny]) + v_world * (0.5 * pattern.stance_time)
        land += np.clip(RAIBERT_GAIN * (vel_xy - v_world), -0.08, 0.08)
        speed = float(np.hypot(*v_world))
        direction = v_world / speed if speed > 0.05 else yaw_rot[:2, 0]
        fx, fy, fz = self.terrain.foothold(land[0], land[1], direction, pos[2])
        self.swing_target = self.swing_target.copy()
        self.swing_target[i] = (fx, fy, fz + self.foot_radius - LANDING_PRESS)
        start = self.swing_start[i]
        between = [self.terrain.height(start[0] + (fx - start[0]) * u, start[1] + (fy - start[1]) * u, pos[2])
                   for u in (0.25, 0.5, 0.75)]
        self.swing_apex[i] = max(between) + self.foot_radius

    def _update(self, dt: float) -> None:
        data, cmd = self.data, self.command
        pos, rot = self._pose()
        yaw, pitch, roll = self._euler(rot)
        if self.fallen or self._fall_now(pos, rot):
            self.fallen = True
            self.clock.running = False
            data.ctrl[self.act.ravel()] = np.tile(FOLDED, 4)
            return
        self.vel_f += (data.qvel[self.dadr:self.dadr + 2] - self.vel_f) * min(1.0, dt / VEL_FILTER)
        vel_xy = self.vel_f
        yaw_rot = _rz(yaw)

        # -- command filtering and gait choice
        pattern = self._select_gait(pos, yaw, dt)
        self.clock.pattern = pattern
        if cmd.mode == "walk":
            target_v = np.array([cmd.vx, cmd.vy], dtype=float)
            sp = np.hypot(*target_v)
            if sp > pattern.max_speed:
                target_v *= pattern.max_speed / sp
            target_w = float(np.clip(cmd.wz, -MAX_YAW_RATE, MAX_YAW_RATE))
        else:
            target_v, target_w = np.zeros(2), 0.0
        if cmd.mode == "lie":
            h_target = LIE_HEIGHT
        else:
            h_target = STAND_HEIGHT if cmd.height is None else float(cmd.height)
        if self.clock.running:  # never crouch below walking height while stepping
            h_target = max(h_target, MIN_HEIGHT)
        elif abs(self.h_ref - h_target) > 0.03:  # stand up (or crouch) first, then walk
            target_v, target_w = np.zeros(2), 0.0
        self.h_ref = _approach(self.h_ref, h_target, HEIGHT_RATE * dt)
        dv = target_v - self.v_ref
        n = np.hypot(*dv)
        if n > MAX_ACCEL * dt:
            dv *= MAX_ACCEL * dt / n
        self.v_ref = self.v_ref + dv
        self.wz_ref = _approach(self.wz_ref, target_w, MAX_YAW_ACCEL * dt)

        # -- gait clock: run while asked to move, stop with all feet down once at rest
        moving = np.hypot(*target_v) > 1e-3 or abs(target_w) > 1e-3 or np.hypot(*self.v_ref) > 1e-3 \
            or abs(self.wz_ref) > 1e-3
        if cmd.mode != "lie" and np.hypot(*vel_xy) > CATCH_SPEED and abs(self.h_ref - h_target) < 0.03:
            moving = True  # balance reflex: a shove starts the gait, the footholds catch the body
        if moving:
            self.idle = 0.0
            self.clock.running = True
        elif self.clock.running:
            self.idle += dt
            if self.idle >= pattern.period and self.clock.all_stance_window():
                self.clock.running = False
        self.clock.advance(dt)
        stance = self.clock.in_stance()
        progress = self.clock.swing_progress()

        feet = data.geom_xpos[self.feet_geoms]
        for i in range(4):
            if self.was_stance[i] and not stance[i]:  # lift-off
                self.swing_start[i] = feet[i]
                self.replanned[i] = False
                self._plan_swing(i, 0.0, pos, yaw_rot, vel_xy, pattern)
                self.ground[i] = self.swing_target[i, 2] - self.foot_radius + LANDING_PRESS
            elif not stance[i] and not self.replanned[i] and progress[i] > 0.3:
                self.replanned[i] = True
                self._plan_swing(i, progress[i], pos, yaw_rot, vel_xy, pattern)
                self.ground[i] = self.swing_target[i, 2] - self.foot_radius + LANDING_PRESS
            elif stance[i] and not self.was_stance[i]:  # touchdown
                f = feet[i]
                g = self.terrain.height(f[0], f[1], f[2] + 0.05)
                self.ground[i] = g
                self.anchor[i] = (f[0], f[1], min(f[2], g + self.foot_radius - 0.002))
        self.was_stance = stance

        # -- body reference: follows the command, stays near the measured trunk
        alpha = min(1.0, dt / 0.15)
        self.ground_ref += (float(self.ground.mean()) - self.ground_ref) * alpha
        hx = yaw_rot[:2, 0]
        front = 0.5 * (self.ground[0] + self.ground[1]) - 0.5 * (self.ground[2] + self.ground[3])
        span = float(hx @ (0.5 * (self.anchor[0, :2] + self.anchor[1, :2]) - 0.5 * (self.anchor[2, :2] + self.anchor[3, :2])))
        slope = -math.atan2(front, max(span, 0.3))
        self.pitch_ref += (float(np.clip(slope, -0.3, 0.3)) - self.pitch_ref) * alpha
        self.yaw_ref += self.wz_ref * dt
        dyaw = (self.yaw_ref - yaw + math.pi) % (2 * math.pi) - math.pi
        self.yaw_ref = yaw + float(np.clip(dyaw, -YAW_LEASH, YAW_LEASH))
        self.body_xy = self.body_xy + (_rz(self.yaw_ref)[:2, :2] @ self.v_ref) * dt
        if not self.clock.running:
            centre = self.anchor[:, :2].mean(axis=0)
            self.body_xy += (centre - self.body_xy) * min(1.0, dt / 0.5)
        off = self.body_xy - pos[:2]
        d = np.hypot(*off)
        if d > BODY_LEASH:
            self.body_xy = pos[:2] + off * (BODY_LEASH / d)
        body_ref = np.array([self.body_xy[0], self.body_xy[1], self.ground_ref + self.h_ref])
        rot_ref = _rz(self.yaw_ref) @ _ry(self.pitch_ref)

        # -- foot targets in the trunk frame
        targets = np.empty((4, 3))
        for i in range(4):
            if stance[i]:
                targets[i] = rot_ref.T @ (self.anchor[i] - body_ref)
            else:
                w = swing_point(self.swing_start[i], self.swing_target[i], float(progress[i]),
                                pattern.swing_height, self.swing_apex[i])
                targets[i] = rot.T @ (w - pos)

        # -- leg IK (Pinocchio) and stance-force feed-forward
        q, jac, _ = self.kin.solve(targets, self.q_prev)
        self.q_prev = q
        n_stance = int(stance.sum())
        cmd_q = q.copy()
        if n_stance:
            force = rot.T @ np.array([0.0, 0.0, self.mass * 9.81 / n_stance])
            for i in range(4):
                if stance[i]:
                    cmd_q[i] += -(jac[i].T @ force) / self.kp[i]
        data.ctrl[self.act.ravel()] = np.clip(cmd_q, self.ctrl_lo, self.ctrl_hi).ravel()
