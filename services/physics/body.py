"""The robot's body in the world: its command input, its controller, and its measured state.

The state is *detected* from the simulation, never declared by a controller: roll and
pitch from the trunk's orientation, a fall when |roll| or |pitch| exceeds 0.5 rad or the
trunk is closer than 0.12 m to the surface under it, the floor from the static surface
under the trunk, and the box on the tray from the box's pose in the tray's frame.

The controller is the locomotion "firmware" (`services.physics.locomotion`) when it
imports; otherwise `JointPoseController`, a plain joint PD stand/lie controller, holds
the robot (it cannot walk), so the world works and is testable on its own.
"""

from __future__ import annotations

import logging
import math

import mujoco
import numpy as np

from .command import BodyCommand
from .world import BOX_HALF, World

log = logging.getLogger("overseer.physics.body")

FALL_ANGLE = 0.5  # rad
FALL_HEIGHT = 0.12  # m, trunk centre above the surface under it
STAND_HEIGHT = 0.38  # m, trunk centre when standing (quadruped.xml)
TRAY_ABOVE_TRUNK = 0.06  # m, tray top above the trunk centre (quadruped.xml)
LEGS = ("FL", "FR", "RL", "RR")
JOINTS = ("hip", "thigh", "calf")
TRAY_INNER = (0.20, 0.18)  # m, half extents of the tray's inner area (quadruped.xml)

try:
    from .world import DOCK_TRAY_HEIGHT
except Exception:  # pragma: no cover
    DOCK_TRAY_HEIGHT = 0.26
LIE_HEIGHT = DOCK_TRAY_HEIGHT - TRAY_ABOVE_TRUNK


def euler(rot: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) of a rotation matrix (z-y-x convention)."""
    r = np.asarray(rot).reshape(3, 3)
    yaw = math.atan2(r[1, 0], r[0, 0])
    pitch = -math.asin(max(-1.0, min(1.0, float(r[2, 0]))))
    roll = math.atan2(r[2, 1], r[2, 2])
    return roll, pitch, yaw


def floor_of(surface_geom: str, surface_z: float, second_floor_z: float) -> str:
    """'first', 'stairs' or 'second' from the static surface under the robot."""
    if surface_geom.startswith("floor_step_"):
        return "stairs"
    if surface_geom == "floor_mezzanine":
        return "second"
    if surface_geom == "floor_ground":
        return "first"
    if surface_z > second_floor_z - 0.05:
        return "second"
    return "first" if surface_z < 0.05 else "stairs"


class JointPoseController:
    """Fallback: joint PD (the servos' own) to a standing or lying pose, feet under the hips.

    Used only when the locomotion controller cannot be imported; it ignores velocities.
    """

    THIGH = 0.25
    CALF = 0.25
    FOOT_R = 0.025
    HEIGHT_RATE = 0.15  # m/s, how fast the pose moves between heights
    SAG_GAIN = 2.0  # 1/s, integral gain that removes the servos' sag under the body's weight

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, prefix: str = ""):
        self.model, self.data, self.prefix = model, data, prefix
        self.acts = np.array([model.actuator(f"{prefix}{leg}_{j}_motor").id for leg in LEGS for j in JOINTS])
        self.joints = np.array([model.joint(f"{prefix}{leg}_{j}_joint").id for leg in LEGS for j in JOINTS])
        self.qadr = model.jnt_qposadr[self.joints]
        self.dadr = model.jnt_dofadr[self.joints]
        root = model.joint(f"{prefix}root").id
        self.root_q, self.root_v = int(model.jnt_qposadr[root]), int(model.jnt_dofadr[root])
        self.command = BodyCommand()
        self.height = STAND_HEIGHT
        self.ground = 0.0
        self.sag = 0.0
        self.trunk = int(model.jnt_bodyid[root])
        self._last_t = data.time

    def joints_for(self, height: float) -> np.ndarray:
        d = min(max(height - self.FOOT_R, 0.05), self.THIGH + self.CALF - 1e-3)
        theta = math.acos(d / (self.THIGH + self.CALF))
        return np.tile([0.0, theta, -2.0 * theta], 4)

    def target_height(self) -> float:
        if self.command.mode == "lie":
            return LIE_HEIGHT
        return self.command.height if self.command.height is not None else STAND_HEIGHT

    def set_command(self, command) -> None:
        self.command = command

    def step(self) -> None:
        dt = max(0.0, self.data.time - self._last_t)
        self._last_t = self.data.time
        target = self.target_height()
        step = self.HEIGHT_RATE * dt
        self.height += min(max(target - self.height, -step), step)
        measured = self.data.xpos[self.trunk][2] - self.ground
        self.sag = min(max(self.sag + self.SAG_GAIN * (self.height - measured) * dt, -0.03), 0.05)
        self.data.ctrl[self.acts] = self.joints_for(self.height + self.sag)

    def reset_pose(self, data: mujoco.MjData | None = None, x: float | None = None,
                   y: float | None = None, yaw: float | None = None, ground: float = 0.0) -> None:
        data = self.data if data is None else data
        q = data.qpos
        x = float(q[self.root_q]) if x is None else x
        y = float(q[self.root_q + 1]) if y is None else y
        if yaw is None:
            _, _, yaw = euler(data.xmat[self.model.jnt_bodyid[self.model.joint(f"{self.prefix}root").id]])
        self.height = STAND_HEIGHT
        self.sag = 0.0
        self.ground = ground
        q[self.root_q:self.root_q + 3] = (x, y, ground + STAND_HEIGHT + 0.01)
        q[self.root_q + 3:self.root_q + 7] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        q[self.qadr] = self.joints_for(STAND_HEIGHT)
        data.qvel[self.root_v:self.root_v + 6] = 0.0
        data.qvel[self.dadr] = 0.0
        data.ctrl[self.acts] = self.joints_for(STAND_HEIGHT)
        self.command = BodyCommand()
        self._last_t = data.time
        mujoco.mj_forward(self.model, data)


def _make_controller(world: World, kind: str):
    if kind in ("auto", "locomotion"):
        try:
            from .locomotion import LocomotionController
            return LocomotionController(world.model, world.data, prefix=world.prefix), "locomotion"
        except Exception as exc:
            if kind == "locomotion":
                raise
            log.warning("locomotion controller unavailable (%s: %s); using the joint PD stand/lie controller",
                        type(exc).__name__, exc)
    if kind not in ("auto", "locomotion", "pd"):
        raise ValueError(f"controller must be auto, locomotion or pd, got {kind!r}")
    return JointPoseController(world.model, world.data, prefix=world.prefix), "pd"


class RobotBody:
    """The simulated robot: commands in, detected state out."""

    def __init__(self, world: World, controller: str = "auto"):
        if not world.has_robot:
            raise ValueError("the world has no robot")
        self.world = world
        self.ctl, self.controller = _make_controller(world, controller)
        self.command = BodyCommand()
        self._tray_done = False
        self.tray_speed = 0.0  # m/s, the tray rollers' surface speed applied at the last step
        m = world.model
        root = m.joint(world.prefix + "root").id
        self.root_v = int(m.jnt_dofadr[root])
        self.second_floor_z = world.places["second_goal"].pos[2]

    def set_command(self, vx: float = 0.0, vy: float = 0.0, wz: float = 0.0,
                    height: float | None = None, mode: str = "stand", tray: float = 0.0) -> None:
        cmd = BodyCommand(float(vx), float(vy), float(wz), None if height is None else float(height), mode, float(tray))
        if (cmd.mode, cmd.tray) != (self.command.mode, self.command.tray):
            self._tray_done = False
        self.ctl.set_command(cmd)
        self.command = cmd

    def _tray_in_effect(self) -> float:
        """The tray rollers' surface speed to apply now.  They run only while lying (docked), so a
        box cannot be rolled off a standing or walking robot, and stop once the box reaches
        the far rim (the end-of-travel sensor of a powered roller top), so they do not
        scrub under a box that has arrived."""
        tray = self.command.tray
        if self.command.mode != "lie" or tray == 0.0:
            return 0.0
        rel = self._box_in_tray()
        if rel is None or not (0.8 * BOX_HALF < rel[2] < 1.3 * BOX_HALF and abs(rel[0]) < TRAY_INNER[0]):
            self._tray_done = False
            return tray
        short = TRAY_INNER[1] - BOX_HALF - math.copysign(1.0, tray) * rel[1]  # m still to go to the far rim
        # stop within 5 mm of the rim; start again only if the box rebounds more than 1.5 cm
        # (hysteresis: no stop-start chatter at the rim)
        self._tray_done = short < 0.005 or (self._tray_done and short < 0.015)
        return 0.0 if self._tray_done else tray

    def _drive_tray(self) -> None:
        w = self.world
        if len(w.tray_roller_acts):
            self.tray_speed = self._tray_in_effect()
            # roller axes point along the trunk's x: a negative spin carries toward +y (left)
            w.data.ctrl[w.tray_roller_acts] = -self.tray_speed / w.tray_roller_radius

    def step(self) -> None:
        self._drive_tray()
        try:
            self.ctl.step()
        except Exception:
            if self.controller == "pd":
                raise
            # a firmware crash must not stop the world: hold the pose with joint PD instead
            log.exception("locomotion controller failed; holding the robot with the joint PD controller")
            w = self.world
            self.ctl, self.controller = JointPoseController(w.model, w.data, prefix=w.prefix), "pd"
            x, y, z = (float(v) for v in w.data.xpos[w.trunk])
            self.ctl.ground = w.surface_below(x, y, z)[0]
            self.ctl.height = z - self.ctl.ground
            self.ctl.set_command(BodyCommand(mode="lie" if self.command.mode == "lie" else "stand",
                                             tray=self.command.tray))
            self.ctl.step()

    def reset(self, x: float | None = None, y: float | None = None, yaw: float | None = None) -> None:
        """Stand the robot up (where it is, or at x, y, yaw) with zero velocity: an operator's pick-up."""
        data = self.world.data
        if self.controller == "locomotion":
            self.ctl.reset_pose(data, x=x, y=y, yaw=yaw)
        else:
            pos = data.xpos[self.world.trunk]
            gx = float(pos[0]) if x is None else x
            gy = float(pos[1]) if y is None else y
            ground, _ = self.world.surface_below(gx, gy, float(pos[2]) + 2.0)
            self.ctl.reset_pose(data, x=x, y=y, yaw=yaw, ground=ground)
        self.command = BodyCommand()

    # ---------------------------------------------------------------- detected state
    def trunk_pose(self) -> tuple[np.ndarray, np.ndarray]:
        w = self.world
        return w.data.xpos[w.trunk].copy(), w.data.xmat[w.trunk].reshape(3, 3).copy()

    def _box_in_tray(self) -> np.ndarray | None:
        """The box centre in the tray's frame (None without a box)."""
        w = self.world
        if not w.has_box:
            return None
        tray_rot = w.data.xmat[w.tray_body].reshape(3, 3)
        return tray_rot.T @ (w.data.xpos[w.box_body] - w.data.xpos[w.tray_body])

    def box_on_tray(self) -> bool:
        """The box lies on the tray, inside its rims, in the tray's frame."""
        rel = self._box_in_tray()
        if rel is None:
            return False
        # inside the rims (a box half on a rim or overhanging the edge is not carried safely)
        # and resting on the rollers, not lifted or tipped
        slack = 0.015
        return bool(abs(rel[0]) < TRAY_INNER[0] - BOX_HALF + slack and abs(rel[1]) < TRAY_INNER[1] - BOX_HALF + slack
                    and 0.8 * BOX_HALF < rel[2] < 1.3 * BOX_HALF)

    def state(self) -> dict:
        w = self.world
        pos, rot = self.trunk_pose()
        roll, pitch, yaw = euler(rot)
        vel = w.data.qvel[self.root_v:self.root_v + 3]
        omega = rot @ w.data.qvel[self.root_v + 3:self.root_v + 6]
        c, s = math.cos(yaw), math.sin(yaw)
        ground, geom = w.surface_below(float(pos[0]), float(pos[1]), float(pos[2]))
        height = float(pos[2] - ground)
        fallen = abs(roll) > FALL_ANGLE or abs(pitch) > FALL_ANGLE or height < FALL_HEIGHT
        return {
            "t": float(w.data.time),
            "x": float(pos[0]), "y": float(pos[1]), "z": float(pos[2]),
            "roll": roll, "pitch": pitch, "yaw": yaw,
            "vx": float(c * vel[0] + s * vel[1]), "vy": float(-s * vel[0] + c * vel[1]), "vz": float(vel[2]),
            "wz": float(omega[2]),
            "height": height,
            "tray_z": float(pos[2] + rot[2, 2] * TRAY_ABOVE_TRUNK),
            "fallen": bool(fallen),
            "mode": self.command.mode,
            "tray": self.tray_speed,
            "box_on_tray": self.box_on_tray(),
            "floor": floor_of(geom, ground, self.second_floor_z),
            "controller": self.controller,
        }
