"""The planner service: queryable `overseer/{cell}/planner/plan` over one world's map.

A Zenoh callback only decodes and validates (bad input is answered right there with a
`bad_request` reply); planning runs on one worker thread, so a long budget never blocks
Zenoh's threads and OMPL is never used from two threads at once.  Every request gets
exactly one reply; no input can stop the service.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from pathlib import Path
from typing import Any

from services.common import keys
from services.common.protocol.planner import PlanReply, PlanRequest, Pose2, Waypoint
from services.common.session import undeclare_all
from services.common.wire import WireError
from services.planner.heightmap import (
    MapParams,
    TraversabilityMap,
    WorldSpec,
    load_or_build,
)
from services.planner.ompl_planner import Planner

log = logging.getLogger("overseer.planner")

REPO = Path(__file__).resolve().parents[2]
#: geom group of the static building in the project's world files, and the name prefix of
#: their walkable surfaces (models/worlds/*.xml say so in their header)
STATIC_GROUP = 0
WALKABLE_PREFIX = "floor_"


def world_for_cell(cell: str) -> WorldSpec:
    """The world file of a cell: models/worlds/<cell>.xml, static building in group 0,
    walkable surfaces named floor_*."""
    return WorldSpec(REPO / "models" / "worlds" / f"{keys.segment(cell, 'cell')}.xml", STATIC_GROUP,
                     WALKABLE_PREFIX)


def resolve(end: Pose2 | str, tmap: TraversabilityMap, what: str) -> tuple[float, float, float | None]:
    """(x, y, yaw) of a request end; a site name gives the site's position and heading."""
    if isinstance(end, str):
        site = tmap.sites.get(end)
        if site is None:
            names = ", ".join(sorted(tmap.sites)) or "none"
            # a name of up to 64 KiB fits in a request; its whole echo would not fit in the reply
            shown = repr(end) if len(end) <= 64 else f"{end[:64]!r}... ({len(end)} characters)"
            raise LookupError(f"unknown_site: {what} {shown} is not a site of the world (sites: {names})")
        return site[0], site[1], site[3]
    return end.x, end.y, end.yaw


def answer(planner: Planner, request: PlanRequest) -> PlanReply:
    """Plan one request (no bus involved); never raises."""
    t0 = time.perf_counter()
    try:
        start = resolve(request.start, planner.map, "start")
        goal = resolve(request.goal, planner.map, "goal")
    except LookupError as exc:
        msg = str(exc.args[0])
        return PlanReply(ok=False, code="unknown_site", reason=msg, plan_s=time.perf_counter() - t0)
    try:
        res = planner.plan(start, goal, request.budget_s, start_tolerance=request.start_tolerance)
    except Exception as exc:  # a bug must not take the service down; say what happened
        log.exception("planner fault")
        return PlanReply(ok=False, code="internal", reason=f"internal: {type(exc).__name__}: {exc}",
                         plan_s=time.perf_counter() - t0)
    return PlanReply(ok=res.ok, code=res.code, reason=res.reason, length=res.length, plan_s=res.plan_s,
                     start_offset=res.start_offset,
                     waypoints=[Waypoint(x=w.x, y=w.y, z=w.z, yaw=w.yaw) for w in res.waypoints])


class PlannerService:
    """Serves plan queries for one cell on an open Zenoh session until `stop`."""

    def __init__(self, session, cell: str, planner: Planner, *, max_waiting: int = 16):
        self.session = session
        self.cell = keys.segment(cell, "cell")
        self.planner = planner
        self.key = keys.planner_plan(self.cell)
        self.max_waiting = max_waiting
        self._queue: queue.Queue = queue.Queue()
        self._decls: list[Any] = []
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.served = 0

    @classmethod
    def for_world(cls, session, cell: str, world: WorldSpec, params: MapParams | None = None,
                  **kw) -> "PlannerService":
        return cls(session, cell, Planner(load_or_build(world, params)), **kw)

    def start(self) -> None:
        self._thread = threading.Thread(target=self._loop, name="planner-worker", daemon=True)
        self._thread.start()
        self._decls.append(self.session.declare_queryable(self.key, self._on_query))
        self._decls.append(self.session.liveliness().declare_token(keys.alive(self.cell, "planner")))

    def stop(self) -> None:
        undeclare_all(self._decls)
        self._stop.set()
        self._queue.put(None)
        if self._thread is not None:
            self._thread.join(timeout=35.0)

    # --- handlers ----------------------------------------------------------------------
    def _reply(self, query, reply: PlanReply) -> None:
        try:
            query.reply(self.key, reply.encode())
        except Exception as exc:  # the asker may be gone; nothing else to do
            log.warning("cannot send a plan reply: %s", exc)

    def _on_query(self, query) -> None:
        try:
            payload = query.payload
            if payload is None:
                raise WireError("empty query: send a PlanRequest {start, goal, budget_s} as payload")
            request = PlanRequest.decode(payload)
        except WireError as exc:
            self._reply(query, PlanReply(ok=False, code="bad_request", reason=f"bad_request: {exc}"))
            return
        except Exception as exc:
            self._reply(query, PlanReply(ok=False, code="bad_request",
                                         reason=f"bad_request: {type(exc).__name__}: {exc}"))
            return
        if self._queue.qsize() >= self.max_waiting:
            self._reply(query, PlanReply(ok=False, code="busy",
                                         reason=f"busy: {self._queue.qsize()} plan requests are waiting"))
            return
        self._queue.put((query, request))

    def _loop(self) -> None:
        while not self._stop.is_set():
            item = self._queue.get()
            if item is None:
                break
            query, request = item
            reply = answer(self.planner, request)
            log.info("plan %s -> %s: %s in %.3f s", request.start, request.goal,
                     "ok %.2f m" % reply.length if reply.ok else reply.reason, reply.plan_s)
            self._reply(query, reply)
            self.served += 1
            del query, item  # drop the query now: that finalises the asker's get
