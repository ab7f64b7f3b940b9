"""Named places of the cell (sites of its world file) and goal parsing for operators.

The machine services take their default goals and the docking pose from the same MJCF
building file the physics service and the planner use (`models/worlds/<cell>.xml`), so
there is one source for where the belt's end and the second floor are.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class Place:
    name: str
    x: float
    y: float
    z: float
    yaw: float


def world_file(cell: str) -> Path:
    return REPO / "models" / "worlds" / f"{cell}.xml"


@lru_cache(maxsize=8)
def load_places(path: str) -> dict[str, Place]:
    """Every site of a world file: position and heading (rotation about z)."""
    import mujoco

    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"no world file {p}")
    model = mujoco.MjModel.from_xml_path(str(p))
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    out = {}
    for i in range(model.nsite):
        name = model.site(i).name
        if not name:
            continue
        m = data.site_xmat[i].reshape(3, 3)
        pos = data.site_xpos[i]
        out[name] = Place(name, float(pos[0]), float(pos[1]), float(pos[2]), math.atan2(m[1, 0], m[0, 0]))
    return out


def parse_xy(text: str) -> tuple[float, float, float | None]:
    """'X,Y' or 'X,Y,YAW' (metres, radians) -> (x, y, yaw or None); ValueError with the reason."""
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) not in (2, 3):
        raise ValueError(f"expected X,Y or X,Y,YAW (metres, radians), got {text!r}")
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise ValueError(f"expected numbers in X,Y[,YAW], got {text!r}") from None
    if not all(math.isfinite(v) for v in vals):
        raise ValueError(f"coordinates must be finite, got {text!r}")
    return vals[0], vals[1], (vals[2] if len(vals) == 3 else None)
