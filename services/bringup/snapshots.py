"""Pictures of the four stages of the paper's Figure 6, from the physics service's camera.

Figure 6 shows: the initial position, the first goal reached, climbing the stairs, the
second goal reached.  The bring-up asks `overseer/{cell}/sim/snapshot` for a PNG when the
cell reaches each stage: before the delivery starts, on event 3 (first goal reached),
when the robot's body state first says `floor: stairs` (or its trunk rose 0.15 m) after
event 9 (second goal started), or at the latest on event 11, and on event 11 (second goal
reached).  Requests run in a worker thread so the event stream never waits for rendering.
"""

from __future__ import annotations

import queue
import threading
from pathlib import Path

import msgpack

from services.common import keys

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
STAGES = (
    ("1-initial-position", "initial position"),
    ("2-first-goal-reached", "first goal reached"),
    ("3-climbing-the-stairs", "climbing the stairs"),
    ("4-second-goal-reached", "second goal reached"),
)
#: a SnapshotRequest (services/common/protocol/physics.py) of the overview camera
SNAPSHOT_REQUEST = msgpack.packb({"v": 1, "camera": "overview", "width": 960, "height": 600})
CLIMB_RISE = 0.15  # m of trunk rise after event 9 that counts as "on the stairs"


def png_from_reply(raw: bytes) -> bytes:
    """The PNG in a snapshot reply: raw PNG bytes, or a msgpack map with a `png` field."""
    if raw.startswith(PNG_MAGIC):
        return raw
    try:
        obj = msgpack.unpackb(raw, raw=False)
    except Exception:
        raise ValueError("snapshot reply is neither a PNG nor a msgpack map") from None
    if isinstance(obj, dict):
        for k in ("png", "image", "data"):
            v = obj.get(k)
            if isinstance(v, (bytes, bytearray)) and bytes(v).startswith(PNG_MAGIC):
                return bytes(v)
        if obj.get("ok") is False or "reason" in obj:
            raise ValueError(f"snapshot refused: {obj.get('reason', obj)}")
    raise ValueError("snapshot reply holds no PNG")


def _floor(payload: bytes) -> str | None:
    """BodyState.floor ("first" | "stairs" | "second") if the payload carries it."""
    try:
        obj = msgpack.unpackb(payload, raw=False)
    except Exception:
        return None
    return obj.get("floor") if isinstance(obj, dict) else None


def _trunk_z(payload: bytes) -> float | None:
    try:
        obj = msgpack.unpackb(payload, raw=False)
    except Exception:
        return None
    if not isinstance(obj, dict):
        return None
    for k in ("z",):
        if isinstance(obj.get(k), (int, float)):
            return float(obj[k])
    for k in ("pose", "position", "pos"):
        v = obj.get(k)
        if isinstance(v, dict) and isinstance(v.get("z"), (int, float)):
            return float(v["z"])
        if isinstance(v, (list, tuple)) and len(v) >= 3 and isinstance(v[2], (int, float)):
            return float(v[2])
    return None


class Figure6:
    """Takes the four stage pictures into `folder`; `taken` maps stage -> path or error text."""

    def __init__(self, session, cell: str, folder: str | Path, notify=print, robot: str = "*"):
        self.session, self.cell = session, cell
        self.folder = Path(folder)
        self.notify = notify
        self.taken: dict[str, str] = {}
        self.errors: dict[str, str] = {}
        self._asked: set[str] = set()
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._work, name="bringup-snapshots", daemon=True)
        self._thread.start()
        self._z0: float | None = None
        self._watch_climb = False
        self._sub = None
        self._robot_key = f"{keys.cell_root(cell)}/body/{robot}/state"

    def request(self, stage_index: int) -> None:
        stem = STAGES[stage_index][0]
        if stem in self._asked:
            return
        self._asked.add(stem)
        self._q.put(stem)

    def on_event(self, event: int | None) -> None:
        if event == 3:
            self.request(1)
        elif event == 9:
            self._arm_climb()
        elif event == 11:
            self.request(2)  # no rise seen (or no body state): take it now, before the goal picture
            self.request(3)
            self._disarm()

    def _arm_climb(self) -> None:
        if self._sub is not None:
            return
        self._z0 = None
        try:
            self._sub = self.session.declare_subscriber(self._robot_key, self._on_body)
        except Exception:
            self._sub = None

    def _on_body(self, sample) -> None:
        raw = sample.payload.to_bytes()
        if _floor(raw) == "stairs":
            self.request(2)
            return
        z = _trunk_z(raw)
        if z is None:
            return
        if self._z0 is None:
            self._z0 = z
        elif z - self._z0 >= CLIMB_RISE:
            self.request(2)

    def _disarm(self) -> None:
        if self._sub is not None:
            try:
                self._sub.undeclare()
            except Exception:
                pass
            self._sub = None

    def _work(self) -> None:
        key = keys.sim_query(self.cell, "snapshot")
        while True:
            stem = self._q.get()
            if stem is None:
                return
            try:
                raw = None
                for reply in self.session.get(key, payload=SNAPSHOT_REQUEST, timeout=20.0):
                    if reply.ok is not None:
                        raw = reply.ok.payload.to_bytes()
                        break
                    raise ValueError(reply.err.payload.to_bytes().decode(errors="replace"))
                if raw is None:
                    raise ValueError(f"no reply on {key} (is the physics service running?)")
                png = png_from_reply(raw)
                self.folder.mkdir(parents=True, exist_ok=True)
                path = self.folder / f"fig6-{stem}.png"
                path.write_bytes(png)
                self.taken[stem] = str(path)
                self.notify(f"   snapshot: {path} ({len(png) // 1024} KiB)")
            except Exception as exc:
                self.errors[stem] = str(exc)
                self.notify(f"   snapshot {stem} failed: {exc}")

    def close(self, wait: float = 25.0) -> None:
        self._disarm()
        self._q.put(None)
        self._thread.join(timeout=wait)
