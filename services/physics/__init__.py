"""The shared MuJoCo world: building, stairs, conveyor, box and quadruped, served over Zenoh.

Offscreen rendering needs its GL backend chosen before MuJoCo is first imported, so the
package picks OSMesa (headless, Debian libosmesa6) unless MUJOCO_GL is already set.
"""

import os as _os

_os.environ.setdefault("MUJOCO_GL", "osmesa")
if _os.environ["MUJOCO_GL"] == "osmesa":
    _os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
