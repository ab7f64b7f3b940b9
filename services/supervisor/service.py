"""The supervisor service: the Zenoh shell around `Engine` and `Journal`.

Threads and why:

- Zenoh callback threads do only what needs no state: rate limit, size and schema checks,
  the machine id from the LAST key segment.  Bad input is answered there (with the last
  committed state) and never reaches the engine.
- One decision thread owns the engine and the journal writer.  It takes every submission
  that is waiting, decides them in arrival order, commits them in ONE transaction (group
  commit, one fsync), and only then sends the replies, the log publications and the new
  state.  So nothing the outside sees ever runs ahead of the disk, and under load many
  decisions share one fsync.  If a commit fails the service stops without replying: the
  machines see no grant (fail-safe) and a restart recovers the committed state.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from dataclasses import dataclass
from typing import Any

import zenoh

from services.common import keys
from services.common.protocol.supervisor import (AdminReply, AdminRequest, Decision, EventSubmission,
                                                 LogEntry, LogPage)
from services.common.wire import MAX_PAYLOAD, WireError, to_bytes
from services.supervisor.engine import CompiledModel, Engine, RateLimiter, Record
from services.supervisor.journal import Journal, Recovery

log = logging.getLogger("overseer.supervisor")

LOG_PAGE_DEFAULT = 200
LOG_PAGE_MAX = 1000
_PAGE_BUDGET = MAX_PAYLOAD - 2048  # keep a LogPage under the 64 KiB wire limit


class _Throttled:
    """Log rejections without letting a flood flood the log: a few per key, then a count."""

    def __init__(self, logger: logging.Logger, per_window: int = 5, window: float = 10.0):
        self.logger, self.per_window, self.window = logger, per_window, window
        self._seen: dict[str, list[float | int]] = {}
        self._lock = threading.Lock()

    def warning(self, key: str, msg: str) -> None:
        now = time.monotonic()
        with self._lock:
            start, count, dropped = self._seen.get(key, (now, 0, 0))
            if now - start > self.window:
                if dropped:
                    self.logger.warning("%s: %d similar rejections not logged", key, dropped)
                start, count, dropped = now, 0, 0
            count += 1
            if count > self.per_window:
                self._seen[key] = [start, count, dropped + 1]
                return
            self._seen[key] = [start, count, dropped]
        self.logger.warning("%s", msg)


@dataclass
class _Work:
    kind: str  # "event" | "admin"
    query: Any
    machine: str = ""
    submission: EventSubmission | None = None
    admin: AdminRequest | None = None


def recover(engine: Engine, journal: Journal, repair: bool = False) -> Recovery:
    """Open the journal and bring the engine to its last committed state."""
    rec = journal.open(repair=repair)
    if rec.snapshot is not None:
        engine.restore(rec.snapshot)
    for r in rec.records:
        engine.apply(r)
    return rec


class SupervisorService:
    """Runs the supervisor of one cell on an open Zenoh session until `stop`."""

    def __init__(self, session: zenoh.Session, cell: str, model: CompiledModel, journal: Journal, *,
                 rate_limit: float = 200.0, burst: int = 100, max_batch: int = 1024,
                 repair: bool = False) -> None:
        self.session = session
        self.cell = keys.segment(cell, "cell")
        self.model = model
        self.journal = journal
        self.engine = Engine(model)
        self.limiter = RateLimiter(rate_limit, burst)
        self._limiter_lock = threading.Lock()
        self.max_batch = max_batch
        self.repair = repair
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._thread: threading.Thread | None = None
        self._decls: list[Any] = []
        self._committed = (0, model.sup_initial)
        self._state_bytes = b""
        self.fatal: BaseException | None = None
        self.stopped = threading.Event()
        self._rejections = _Throttled(log)
        self.recovery: Recovery | None = None
        self.key_event_prefix = keys.supervisor_event(self.cell, "X")[:-1]
        self.key_state = keys.supervisor_state(self.cell)
        self.key_log = keys.supervisor_log(self.cell)
        self.key_admin = keys.supervisor_admin(self.cell)
        self.decisions = 0
        self.commits = 0

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> Recovery:
        self.recovery = recover(self.engine, self.journal, self.repair)
        self._publish_view()
        s = self.session
        self._pub_state = s.declare_publisher(self.key_state)
        self._pub_log = s.declare_publisher(self.key_log)
        self._decls += [self._pub_state, self._pub_log]
        self._thread = threading.Thread(target=self._loop, name="supervisor-decisions", daemon=True)
        self._thread.start()
        self._decls.append(s.declare_queryable(keys.supervisor_event(self.cell), self._on_event))
        self._decls.append(s.declare_queryable(self.key_state, self._on_state))
        self._decls.append(s.declare_queryable(self.key_log, self._on_log))
        self._decls.append(s.declare_queryable(self.key_admin, self._on_admin))
        self._token = s.liveliness().declare_token(keys.alive(self.cell, "supervisor"))
        self._decls.append(self._token)
        self._pub_state.put(self._state_bytes)
        return self.recovery

    def stop(self) -> None:
        for d in reversed(self._decls):
            try:
                d.undeclare()
            except Exception:
                pass
        self._decls.clear()
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join(timeout=10)
            self._thread = None
        self.journal.close()
        self.stopped.set()

    # ------------------------------------------------------------------ callbacks
    def _reply(self, query, payload: bytes) -> None:
        try:
            query.reply(query.key_expr, payload, express=True)
        except Exception as exc:  # the querier may be gone; that is its problem, not ours
            log.debug("reply failed: %s", exc)
        finally:
            try:
                query.drop()
            except Exception:
                pass

    def _refuse(self, query, who: str, code: str, reason: str) -> None:
        seq, state = self._committed
        self._rejections.warning(f"{who}/{code}", f"refused submission on {query.key_expr}: {reason}")
        self._reply(query, Decision(accepted=False, code=code, reason=reason,
                                    supervisor_seq=seq, state=state).encode())

    def _on_event(self, query) -> None:
        try:
            key = str(query.key_expr)
            machine = keys.last_segment(key)
            known = machine in self.engine.memory and key == self.key_event_prefix + machine
            bucket = machine if known else "(unknown machine)"
            with self._limiter_lock:
                allowed = self.limiter.allow(bucket, time.monotonic())
            if not allowed:
                self._refuse(query, bucket, "rate_limited",
                             f"rate limited: {bucket} exceeded {self.limiter.describe()}; submission dropped")
                return
            if not known:
                self._refuse(query, bucket, "unknown_machine",
                             f"unknown machine {machine!r} in key {key!r} (machines of cell {self.cell!r}: "
                             f"{', '.join(self.model.machine_ids)}); submit on "
                             f"{self.key_event_prefix}<machine>")
                return
            try:
                payload = query.payload
                sub = EventSubmission.decode(b"" if payload is None else to_bytes(payload))
            except WireError as exc:
                self._refuse(query, machine, "bad_payload", str(exc))
                return
            self._queue.put(_Work("event", query, machine, submission=sub))
        except Exception as exc:  # never let a callback die on input
            log.exception("event query failed")
            self._reply_safe_err(query, f"internal error: {exc}")

    def _on_admin(self, query) -> None:
        try:
            if str(query.key_expr) != self.key_admin:
                self._reply_admin_err(query, f"admin requests go to {self.key_admin} exactly, "
                                      f"not {query.key_expr}")
                return
            try:
                payload = query.payload
                req = AdminRequest.decode(b"" if payload is None else to_bytes(payload))
            except WireError as exc:
                self._reply_admin_err(query, str(exc))
                return
            self._queue.put(_Work("admin", query, admin=req))
        except Exception as exc:
            log.exception("admin query failed")
            self._reply_safe_err(query, f"internal error: {exc}")

    def _reply_admin_err(self, query, reason: str) -> None:
        seq, state = self._committed
        log.warning("refused admin request: %s", reason)
        self._reply(query, AdminReply(accepted=False, reason=reason, supervisor_seq=seq, state=state,
                                      mode=self.engine.mode).encode())

    def _reply_safe_err(self, query, reason: str) -> None:
        try:
            query.reply_err(reason.encode())
            query.drop()
        except Exception:
            pass

    def _on_state(self, query) -> None:
        try:
            query.reply(self.key_state, self._state_bytes, express=True)
        except Exception as exc:
            log.debug("state reply failed: %s", exc)
        finally:
            try:
                query.drop()
            except Exception:
                pass

    def _on_log(self, query) -> None:
        try:
            params = query.parameters
            try:
                since = int(params.get("since", "0") or 0)
                limit = int(params.get("limit", str(LOG_PAGE_DEFAULT)) or LOG_PAGE_DEFAULT)
                if since < 0 or limit < 1:
                    raise ValueError
            except (TypeError, ValueError):
                query.reply_err(f"bad log selector parameters {str(params)!r}: use since=N;limit=M with "
                                f"N >= 0 and 1 <= M <= {LOG_PAGE_MAX}".encode())
                return
            limit = min(limit, LOG_PAGE_MAX)
            recs = self.journal.entries(since, limit + 1)
            entries, size = [], 0
            for r in recs[:limit]:
                e = self._log_entry(r)
                size += len(e.encode())
                if size > _PAGE_BUDGET:
                    break
                entries.append(e)
            complete = len(entries) == len(recs)
            page = LogPage(entries=entries, last=self._committed[0], complete=complete)
            query.reply(self.key_log, page.encode())
        except Exception as exc:
            log.exception("log query failed")
            try:
                query.reply_err(f"internal error: {exc}".encode())
            except Exception:
                pass
        finally:
            try:
                query.drop()
            except Exception:
                pass

    # ------------------------------------------------------------------ decisions
    def _log_entry(self, r: Record) -> LogEntry:
        name = self.model.event_name(r.event) if r.kind == "event" else (
            f"halted: {r.reason}" if r.kind == "halt" else r.reason or "reset")
        return LogEntry(supervisor_seq=r.supervisor_seq, kind=r.kind, machine=r.machine, seq=r.seq,
                        event=r.event, name=name, state=r.state, mode=r.mode, at=r.at, data=r.data)

    def _loop(self) -> None:
        q = self._queue
        while True:
            item = q.get()
            if item is None:
                return
            batch = [item]
            stop = False
            while len(batch) < self.max_batch:
                try:
                    nxt = q.get_nowait()
                except queue.Empty:
                    break
                if nxt is None:
                    stop = True
                    break
                batch.append(nxt)
            try:
                self._process(batch)
            except BaseException as exc:  # a failed commit: stop, reply nothing (fail-safe)
                self.fatal = exc
                log.critical("journal commit failed, supervisor stops without replying: %s", exc)
                for w in batch:
                    try:
                        w.query.drop()
                    except Exception:
                        pass
                self.stopped.set()
                return
            if stop:
                return

    def _process(self, batch: list[_Work]) -> None:
        eng = self.engine
        replies: list[tuple[Any, bytes]] = []
        records: list[Record] = []
        for w in batch:
            if w.kind == "event":
                s = w.submission
                out = eng.decide(w.machine, s.seq, s.event, s.kind, s.data)
                if out.record is not None:
                    records.append(out.record)
                if not out.decision.accepted:
                    self._rejections.warning(f"{w.machine}/{out.decision.code}",
                                             f"{w.machine} seq {s.seq} {s.kind} {s.event}: "
                                             f"{out.decision.code}: {out.decision.reason}")
                replies.append((w.query, out.decision.encode()))
            else:
                req = w.admin
                rec = eng.reset(req.operator, req.reason)
                records.append(rec)
                log.warning("operator reset: %s", rec.reason)
                replies.append((w.query, AdminReply(accepted=True, reason=rec.reason,
                                                    supervisor_seq=rec.supervisor_seq, state=rec.state,
                                                    mode=rec.mode).encode()))
        if records:
            snap = eng.snapshot() if self.journal.snapshot_due(records[-1].supervisor_seq) else None
            self.journal.append(records, snap)  # durable from here on
            self.commits += 1
            self._publish_view()
        self.decisions += len(batch)
        for query, payload in replies:
            self._reply(query, payload)
        if records:
            for r in records:
                self._pub_log.put(self._log_entry(r).encode())
            self._pub_state.put(self._state_bytes)

    def _publish_view(self) -> None:
        self._state_bytes = self.engine.view().encode()
        self._committed = (self.engine.supervisor_seq, self.engine.state)
