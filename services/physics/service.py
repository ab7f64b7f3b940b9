"""The physics service: steps the shared world and serves it over Zenoh.

One simulation thread owns MuJoCo (and the GL context for snapshots).  Bus callbacks never
touch it: subscribers decode and store the latest command, queryables hand the decoded
request and the query itself to the simulation thread, which answers it when it has served
it (a callback never waits: a burst of queries, a slow snapshot cannot tie up the
session's threads).  Bad payloads are answered (queries) or logged and dropped
(subscriptions); nothing a peer sends can stop the loop.

Keys (cell `{cell}`, robot `{robot}`, conveyor `{conveyor}`):
  publishes   sim/clock, body/{robot}/state (every 20 ms of sim time, at most 100/s of
              wall time), conveyor/{conveyor}/state (same cadence)
  subscribes  body/{robot}/cmd, conveyor/{conveyor}/cmd
  queryables  sim/spawn_box, sim/reset_robot, sim/fault, sim/snapshot (PNG bytes); the
              first three change the world and refuse a query on a wildcard key
  liveliness  alive/physics

A walking command is a lease: without a new one for `cmd_timeout` s of sim time the body
stops (zero velocity, same mode), as real quadrupeds' high-level interfaces do.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable

from pydantic import ValidationError

from services.common import keys
from services.common.protocol.physics import (
    BodyCommand,
    BodyState,
    ConveyorCommand,
    ConveyorState,
    FaultRequest,
    ResetRobotRequest,
    SimClock,
    SimReply,
    SnapshotRequest,
    SpawnBoxRequest,
)
from services.common.session import undeclare_all
from services.common.wire import WireError, decode, to_bytes

from .sim import Simulation

log = logging.getLogger("overseer.physics")

STEPS_PER_TICK = 5  # mj_steps between looks at the bus (10 ms of sim time)
MAX_WALL_RATE = 100.0  # Hz, cap on state publications in wall time
ACTIONS = ("spawn_box", "reset_robot", "fault")  # the queries that change the world (snapshot only looks)
EMPTY_MAP = b"\x80"  # msgpack {}: what a query without payload asks for


@dataclass
class _Pending:
    """A decoded request waiting for the simulation thread, with the query to answer."""

    kind: str
    request: Any
    query: Any
    key: str

    def answer(self, payload: bytes, error: bool = False) -> None:
        try:
            if error:
                self.query.reply_err(payload)
            else:
                self.query.reply(self.key, payload)
        except Exception as exc:  # the querier may have given up; that is its problem, not ours
            log.debug("%s: reply failed: %s", self.kind, exc)
        finally:
            try:
                self.query.drop()
            except Exception:
                pass


class PhysicsService:
    def __init__(self, session, sim: Simulation, cell: str = "paper", robot: str = "robot",
                 conveyor: str = "belt", rate: float | None = 1.0, state_period: float = 0.02,
                 cmd_timeout: float = 1.0):
        if rate is not None and not rate > 0:
            raise ValueError(f"rate must be positive or None (as fast as possible), got {rate!r}")
        self.session, self.sim = session, sim
        self.cell, self.robot, self.conveyor = keys.segment(cell, "cell"), robot, conveyor
        self.rate, self.state_period, self.cmd_timeout = rate, float(state_period), float(cmd_timeout)
        self._requests: queue.Queue[_Pending] = queue.Queue()
        self._body_cmd: tuple[BodyCommand, float] | None = None  # (command, wall time received)
        self._belt_cmd: ConveyorCommand | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._drained = threading.Event()  # the loop has ended: queued queries are answered by whoever queues
        self._cmd_sim_time = 0.0
        self._walking = False
        self.bad_payloads = 0
        self.measured_rate = 0.0
        self._decls: list = []

    # ------------------------------------------------------------------ bus side
    def _declare(self) -> None:
        s, c = self.session, self.cell
        self._pub_clock = s.declare_publisher(keys.sim_clock(c))
        self._pub_body = s.declare_publisher(keys.body_state(c, self.robot))
        self._pub_belt = s.declare_publisher(keys.conveyor_state(c, self.conveyor))
        self._decls += [self._pub_clock, self._pub_body, self._pub_belt]
        self._decls.append(s.declare_subscriber(keys.body_cmd(c, self.robot), self._on_body_cmd))
        self._decls.append(s.declare_subscriber(keys.conveyor_cmd(c, self.conveyor), self._on_belt_cmd))
        for name, cls in (("spawn_box", SpawnBoxRequest), ("reset_robot", ResetRobotRequest),
                          ("fault", FaultRequest), ("snapshot", SnapshotRequest)):
            self._decls.append(s.declare_queryable(keys.sim_query(c, name), self._query_handler(name, cls)))
        self._decls.append(s.liveliness().declare_token(keys.alive(c, "physics")))

    def _bad(self, what: str, err: Exception) -> None:
        self.bad_payloads += 1
        if self.bad_payloads <= 20 or self.bad_payloads % 100 == 0:
            log.warning("ignored %s (%d so far): %s", what, self.bad_payloads, err)

    def _on_body_cmd(self, sample) -> None:
        try:
            cmd = decode(BodyCommand, sample.payload)
        except WireError as err:
            self._bad(f"body command on {sample.key_expr}", err)
            return
        with self._lock:
            self._body_cmd = (cmd, time.monotonic())

    def _on_belt_cmd(self, sample) -> None:
        try:
            cmd = decode(ConveyorCommand, sample.payload)
        except WireError as err:
            self._bad(f"conveyor command on {sample.key_expr}", err)
            return
        with self._lock:
            self._belt_cmd = cmd

    def _query_handler(self, kind: str, cls) -> Callable:
        own = keys.sim_query(self.cell, kind)

        def handle(query) -> None:
            key = str(query.key_expr)
            if kind in ACTIONS and key != own:
                err = WireError(f"{kind} changes the world: query exactly {own}, not {key} "
                                "(a wildcard would act on every queryable it matches)")
                self._bad(f"{kind} request", err)
                query.reply_err(SimReply(ok=False, reason=str(err)).encode())
                return
            try:
                payload = query.payload
                raw = to_bytes(payload) if payload is not None else b""
                request = decode(cls, raw or EMPTY_MAP)  # no payload = no fields: the same reasons
            except WireError as err:
                self._bad(f"{kind} request", err)
                query.reply_err(SimReply(ok=False, reason=str(err)).encode())
                return
            except Exception as err:  # pydantic defaults cannot fail, but never let a query crash us
                query.reply_err(SimReply(ok=False, reason=f"{type(err).__name__}: {err}").encode())
                return
            if self._stop.is_set():
                query.reply_err(SimReply(ok=False, reason="physics service is stopping").encode())
                return
            self._requests.put(_Pending(kind, request, query, key))  # answered by the simulation thread
            if self._drained.is_set():  # the loop ended while we queued: nobody else will answer
                self._drain()
        return handle

    # ------------------------------------------------------------------ simulation side
    def _serve(self, p: _Pending) -> None:
        sim, r = self.sim, p.request
        try:
            if p.kind == "spawn_box":
                sim.conveyor.spawn_box()
            elif p.kind == "reset_robot":
                if r.site is not None and r.site not in sim.world.places:
                    raise ValueError(f"unknown site {r.site!r}; known: {', '.join(sorted(sim.world.places))}")
                sim.reset_robot(r.site)
                with self._lock:
                    self._body_cmd = None  # a recovered robot stands still until told otherwise
            elif p.kind == "fault":
                sim.faults.inject(r.kind, force=r.force, direction=r.direction, duration=r.duration)
            elif p.kind == "snapshot":
                p.answer(sim.snapshot(r.camera, r.width, r.height))
                return
        except Exception as err:
            log.info("refused %s: %s", p.kind, err)
            p.answer(SimReply(ok=False, reason=str(err), t=sim.time).encode(), error=True)
            return
        p.answer(SimReply(ok=True, t=sim.time).encode())

    def _apply_commands(self) -> None:
        with self._lock:
            body, self._body_cmd = self._body_cmd, None
            belt, self._belt_cmd = self._belt_cmd, None
        sim = self.sim
        if body is not None:
            cmd = body[0]
            try:
                sim.body.set_command(cmd.vx, cmd.vy, cmd.wz, cmd.height, cmd.mode, cmd.tray)
                self._cmd_sim_time = sim.time
                self._walking = cmd.mode == "walk" and (cmd.vx or cmd.vy or cmd.wz)
            except Exception as err:  # the controller may refuse what the schema allowed
                self._bad("body command", err)
        elif self._walking and self.cmd_timeout > 0 and sim.time - self._cmd_sim_time > self.cmd_timeout:
            log.info("body command lease expired after %.1f s: stopping", self.cmd_timeout)
            c = sim.body.command
            sim.body.set_command(0.0, 0.0, 0.0, c.height, c.mode, c.tray)
            self._walking = False
        if belt is not None:
            try:
                sim.conveyor.set_speed(belt.speed)
            except ValueError as err:
                self._bad("conveyor command", err)

    def _publish(self) -> None:
        sim = self.sim
        body = sim.body.state()
        belt = sim.conveyor.state()
        belt["box_on_tray"] = body["box_on_tray"]
        try:
            clock = SimClock(t=sim.time, rate=self.measured_rate)
            state, belt_state = BodyState(**body), ConveyorState(**belt)
        except ValidationError as err:  # a non-finite state (a diverged simulation): not sent, not fatal
            self._bad("a simulation state that is not finite (not published)", err)
            return
        self._pub_clock.put(clock.encode())
        self._pub_body.put(state.encode())
        self._pub_belt.put(belt_state.encode())

    def stop(self) -> None:
        self._stop.set()

    def _drain(self) -> None:
        """Answer whatever still waits for the simulation thread, once its loop has ended."""
        while True:
            try:
                p = self._requests.get_nowait()
            except queue.Empty:
                return
            p.answer(SimReply(ok=False, reason="physics service stopped").encode(), error=True)

    def run(self, duration: float | None = None) -> None:
        """Serve until stop() (or `duration` s of sim time); undeclares everything on exit."""
        self._declare()
        sim = self.sim
        try:
            wall0, sim0 = time.monotonic(), sim.time
            rate_wall, rate_sim = wall0, sim0
            next_pub, last_pub_wall = sim.time, 0.0
            end = None if duration is None else sim.time + duration
            log.info("physics: cell %s, robot %s (%s controller), conveyor %s, rate %s",
                     self.cell, self.robot, sim.body.controller, self.conveyor,
                     "max" if self.rate is None else f"{self.rate:g}x")
            while not self._stop.is_set() and (end is None or sim.time < end):
                while True:
                    try:
                        self._serve(self._requests.get_nowait())
                    except queue.Empty:
                        break
                self._apply_commands()
                sim.step(STEPS_PER_TICK)
                now = time.monotonic()
                if sim.time >= next_pub - 1e-6 and now - last_pub_wall >= 1.0 / MAX_WALL_RATE:
                    next_pub = max(next_pub + self.state_period, sim.time + 0.5 * self.state_period)
                    last_pub_wall = now
                    self._publish()
                if now - rate_wall >= 1.0:
                    self.measured_rate = (sim.time - rate_sim) / (now - rate_wall)
                    rate_wall, rate_sim = now, sim.time
                if self.rate is not None:
                    ahead = wall0 + (sim.time - sim0) / self.rate - now
                    if ahead > 0:
                        time.sleep(ahead)
                    elif ahead < -0.5:  # fell behind (slow machine): do not try to catch up
                        wall0, sim0 = now, sim.time
        finally:
            self._stop.set()
            self._drained.set()
            self._drain()
            undeclare_all(self._decls)
