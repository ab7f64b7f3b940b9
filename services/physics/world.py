"""The cell's MuJoCo world: the building of `models/worlds/<cell>.xml`, the quadruped of
`models/robots/quadruped.xml` attached at the `robot_start` site, and one box.

Composed with `MjSpec` so the building file stays pure data that other services (the
planner's height map) can read on their own.  The belt's top is aligned here with the
docking height of the locomotion controller (`DOCK_TRAY_HEIGHT`): the one constant that
ties the conveyor to the robot's lying posture.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

REPO = Path(__file__).resolve().parents[2]
WORLDS = REPO / "models" / "worlds"
ROBOT_XML = REPO / "models" / "robots" / "quadruped.xml"

try:  # the locomotion controller owns the docking posture; fall back to its documented value
    from services.physics.locomotion import DOCK_TRAY_HEIGHT
except Exception:  # pragma: no cover - only while the controller is absent or broken
    DOCK_TRAY_HEIGHT = 0.26

#: belt top above the docked tray's top (within the 2 cm a handover allows): the box clears the
#: tray's 6 mm belt-side rim by 9 mm, and the tray's powered rollers carry it on
BELT_CLEARANCE = 0.015
BELT_TOP = DOCK_TRAY_HEIGHT + BELT_CLEARANCE

BOX_HALF = 0.15  # m, half the 0.3 m cube
BOX_MASS = 1.0  # kg

# geom groups (see the header of models/worlds/paper.xml)
GROUP_STATIC, GROUP_ROLLERS, GROUP_ROBOT, GROUP_BOX, GROUP_MARKERS = 0, 1, 2, 3, 4

#: name prefix of the attached robot's elements (bodies, joints, actuators, sensors)
ROBOT_PREFIX = "robot/"

SITES = ("robot_start", "first_goal", "dock", "second_goal", "box_spawn", "belt_end",
         "stairs_foot", "stairs_head")


def world_path(cell: str = "paper") -> Path:
    path = WORLDS / f"{cell}.xml"
    if not path.is_file():
        known = ", ".join(sorted(p.stem for p in WORLDS.glob("*.xml"))) or "none"
        raise FileNotFoundError(f"no world for cell {cell!r} ({path}); known: {known}")
    return path


@dataclass(frozen=True)
class Place:
    """A named site: position and heading (rotation about z)."""

    name: str
    pos: np.ndarray
    yaw: float

    def xy(self) -> tuple[float, float]:
        return float(self.pos[0]), float(self.pos[1])


def _yaw_of(mat: np.ndarray) -> float:
    m = np.asarray(mat).reshape(3, 3)
    return math.atan2(m[1, 0], m[0, 0])


def building_spec(cell: str = "paper") -> mujoco.MjSpec:
    return mujoco.MjSpec.from_file(str(world_path(cell)))


def _site_pose(spec: mujoco.MjSpec, name: str) -> tuple[np.ndarray, float]:
    model = spec.compile()
    sid = model.site(name).id
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    return data.site_xpos[sid].copy(), _yaw_of(data.site_xmat[sid])


def _align_belt(spec: mujoco.MjSpec, belt_top: float) -> float:
    """Move the belt body so its top is at `belt_top`; returns the shift applied (m)."""
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    end = data.site_xpos[model.site("belt_end").id][2]
    shift = float(belt_top - end)
    if abs(shift) > 1e-4:
        belt = spec.body("belt")
        belt.pos = [belt.pos[0], belt.pos[1], belt.pos[2] + shift]
        for name in ("belt_end", "box_spawn"):
            site = spec.site(name)
            site.pos = [site.pos[0], site.pos[1], site.pos[2] + shift]
    return shift


def _add_box(spec: mujoco.MjSpec, pos) -> None:
    spec.add_material(name="cardboard", rgba=[0.76, 0.58, 0.36, 1.0], specular=0.1)
    body = spec.worldbody.add_body(name="box", pos=list(pos))
    body.add_freejoint(name="box")
    body.add_geom(name="box", type=mujoco.mjtGeom.mjGEOM_BOX, size=[BOX_HALF] * 3, mass=BOX_MASS,
                  group=GROUP_BOX, contype=1, conaffinity=3, condim=3, friction=[0.9, 0.02, 0.001],
                  material="cardboard")
    # a tape stripe on top, visual only, so the box reads as a parcel in pictures
    body.add_geom(name="box_tape", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.151, 0.03, 0.151],
                  group=GROUP_BOX, contype=0, conaffinity=0, mass=0, rgba=[0.55, 0.4, 0.22, 1.0])


def build_spec(cell: str = "paper", robot: bool = True, box: bool = True,
               robot_xml: str | Path = ROBOT_XML, prefix: str = ROBOT_PREFIX,
               belt_top: float | None = BELT_TOP) -> mujoco.MjSpec:
    """The composed world as an MjSpec (building + robot at `robot_start` + box at `box_spawn`)."""
    spec = building_spec(cell)
    if belt_top is not None:
        _align_belt(spec, belt_top)
    if robot:
        pos, yaw = _site_pose(spec, "robot_start")
        child = mujoco.MjSpec.from_file(str(robot_xml))
        frame = spec.worldbody.add_frame(pos=list(pos), quat=[math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)])
        frame.attach_body(child.body("trunk"), prefix, "")
    if box:
        pos, _ = _site_pose(spec, "box_spawn")
        _add_box(spec, pos)
    return spec


@dataclass
class World:
    """A compiled world with the indices every part of the simulation needs."""

    model: mujoco.MjModel
    data: mujoco.MjData
    cell: str = "paper"
    prefix: str = ROBOT_PREFIX
    places: dict[str, Place] = field(default_factory=dict)

    def __post_init__(self):
        m = self.model
        mujoco.mj_forward(m, self.data)
        for name in SITES:
            sid = m.site(name).id
            self.places[name] = Place(name, self.data.site_xpos[sid].copy(), _yaw_of(self.data.site_xmat[sid]))
        self.rollers = [j for j in range(m.njnt) if m.joint(j).name.startswith("roller_")]
        self.roller_acts = np.array([a for a in range(m.nu) if m.actuator(a).name.startswith("roller_")], dtype=int)
        self.roller_dofs = np.array([m.jnt_dofadr[j] for j in self.rollers], dtype=int)
        self.roller_radius = float(m.geom("roller_00").size[0])
        self.roller_geoms = np.array([m.geom(f"roller_{i:02d}").id for i in range(len(self.rollers))], dtype=int)
        self.belt_geoms = np.array([g for g in range(m.ngeom) if m.geom(g).name.startswith("belt_")], dtype=int)
        self.floor_geoms = np.array([g for g in range(m.ngeom) if m.geom(g).name.startswith("floor_")], dtype=int)
        self.belt_end = self.places["belt_end"].pos.copy()
        x_start = min(float(self.data.geom_xpos[g][0]) for g in self.roller_geoms) - self.roller_radius
        self.belt_x = (x_start, float(self.belt_end[0]))
        self.belt_y = float(self.belt_end[1])
        self.belt_half_width = float(m.geom("belt_bed").size[1])
        self.has_box = _has(m.body, "box")
        if self.has_box:
            self.box_body = m.body("box").id
            self.box_geom = m.geom("box").id
            jid = m.joint("box").id
            self.box_qadr = int(m.jnt_qposadr[jid])
            self.box_dadr = int(m.jnt_dofadr[jid])
        self.has_robot = _has(m.body, self.prefix + "trunk")
        if self.has_robot:
            self.trunk = m.body(self.prefix + "trunk").id
            self.tray_body = m.body(self.prefix + "tray").id
            tray_bodies = [b for b in range(m.nbody) if b == self.tray_body or m.body_parentid[b] == self.tray_body]
            self.tray_geoms = np.array([g for g in range(m.ngeom) if m.geom_bodyid[g] in tray_bodies], dtype=int)
            self.tray_roller_acts = np.array([a for a in range(m.nu) if m.actuator(a).name.startswith(
                self.prefix + "tray_roller_")], dtype=int)
            self.tray_roller_radius = (float(m.geom(self.prefix + "tray_roller_0").size[0])
                                       if len(self.tray_roller_acts) else 0.0)
            self.robot_geoms = np.array([g for g in range(m.ngeom) if m.geom_group[g] == GROUP_ROBOT], dtype=int)

    @property
    def belt_top(self) -> float:
        return float(self.belt_end[2])

    def surface_below(self, x: float, y: float, from_z: float) -> tuple[float, str]:
        """Height and geom name of the static surface under (x, y), seen from `from_z`."""
        groups = np.zeros(6, dtype=np.uint8)
        groups[GROUP_STATIC] = 1
        gid = np.zeros(1, dtype=np.int32)
        dist = mujoco.mj_ray(self.model, self.data, np.array([x, y, from_z], dtype=float),
                             np.array([0.0, 0.0, -1.0]), groups, 1, -1, gid)
        if dist < 0:
            return 0.0, ""
        return float(from_z - dist), self.model.geom(int(gid[0])).name


def _has(lookup, name: str) -> bool:
    try:
        lookup(name)
        return True
    except KeyError:
        return False


def build_world(cell: str = "paper", robot: bool = True, box: bool = True, prefix: str = ROBOT_PREFIX,
                **kw) -> World:
    spec = build_spec(cell, robot=robot, box=box, prefix=prefix, **kw)
    model = spec.compile()
    return World(model, mujoco.MjData(model), cell=cell, prefix=prefix)
