"""The supervisor's decision logic, pure: no network, no files, no clock except the one given.

`CompiledModel` turns a `des` cell into lookup tables: the supervisor automaton S =
SUPCON(G, E) computed by `des` from the model file (never written by hand here) and each
machine's local automaton.  `Engine` holds the current supervisor state, every machine's
local state (stepped alongside S), the mode and the per-machine idempotency record, and
decides one submission at a time.  An accepted decision comes with the journal `Record`
that makes it durable; `Engine.apply` replays such records on recovery and checks that
they land where they did the first time.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass
from typing import Any

import msgpack

from services.common.protocol.supervisor import Decision, LastEvent, SupervisorState
from services.common.wire import PROTOCOL_VERSION


def decision_bytes(accepted: bool, code: str, reason: str, supervisor_seq: int, state: int) -> bytes:
    """`Decision(...).encode()` without pydantic, for decisions built from our own state
    (the hot path: one per submission); tests check both give the same bytes."""
    return msgpack.packb({"v": PROTOCOL_VERSION, "accepted": accepted, "code": code, "reason": reason,
                          "supervisor_seq": supervisor_seq, "state": state}, use_bin_type=True)


class ModelMismatch(RuntimeError):
    """A journal entry does not replay onto the model (wrong model, or a corrupted journal)."""


@dataclass(frozen=True)
class EventInfo:
    code: int
    name: str
    machine: str
    controllable: bool


class CompiledModel:
    """Dict-based tables of the supervisor and of every machine, built from a `des` cell."""

    def __init__(self, cell) -> None:
        self.cell_name: str = cell.name
        sup = cell.supervisor()
        if sup.n_states == 0:
            raise ValueError(f"model {cell.name!r}: the supervisor is empty (SUPCON found no "
                             "controllable, nonblocking behaviour); nothing can be enforced")
        self.supervisor = sup
        self.machines: dict[str, Any] = dict(cell.machines)
        self.machine_ids: list[str] = list(self.machines)
        self.events: dict[int, EventInfo] = {
            code: EventInfo(code, ev.name, ev.machine, bool(ev.controllable))
            for code, ev in sorted(cell.events.items())}
        self.sup_initial = int(sup.initial)
        self.sup_next: dict[tuple[int, int], int] = {
            (int(s), int(e)): int(d) for s, e, d in sup.transition_list()}
        self.local_initial = {m: int(a.initial) for m, a in self.machines.items()}
        self.local_next: dict[str, dict[tuple[int, int], int]] = {
            m: {(int(s), int(e)): int(d) for s, e, d in a.transition_list()}
            for m, a in self.machines.items()}
        self.local_names: dict[str, list[str]] = {
            m: (list(a.state_names) if a.state_names is not None else [str(i) for i in range(a.n_states)])
            for m, a in self.machines.items()}
        # per supervisor state: events it allows, grouped by machine (sorted by code)
        allowed: dict[int, dict[str, list[int]]] = {}
        for (s, e), _ in sorted(self.sup_next.items()):
            allowed.setdefault(s, {}).setdefault(self.events[e].machine, []).append(e)
        self._allowed = allowed
        self._check_local_states(cell)
        self.digest = self._digest()

    def _check_local_states(self, cell) -> None:
        """Stepping each machine's automaton alongside S must give, in every state of S, the
        machine states `des` says that state stands for (SUPCON's plant-state map)."""
        plant_of = getattr(cell, "supervisor_plant_states", None)
        tuples = getattr(cell, "plant_states", None)
        if plant_of is None or tuples is None:
            return
        expected = {s: dict(zip(self.machine_ids, tuples()[p])) for s, p in enumerate(plant_of())}
        out: dict[int, list[tuple[int, int]]] = {}
        for (src, e), dst in self.sup_next.items():
            out.setdefault(src, []).append((e, dst))
        seen = {self.sup_initial: dict(self.local_initial)}
        todo = [self.sup_initial]
        while todo:
            s = todo.pop()
            for e, dst in out.get(s, ()):
                m = self.events[e].machine
                local = dict(seen[s])
                nxt = self.local_next[m].get((local[m], e))
                if nxt is None:
                    raise ValueError(f"model {self.cell_name!r}: the supervisor allows event {e} in state {s} "
                                     f"but {m} cannot do it in its state {local[m]}")
                local[m] = nxt
                if dst not in seen:
                    seen[dst] = local
                    todo.append(dst)
                elif seen[dst] != local:
                    raise ValueError(f"model {self.cell_name!r}: supervisor state {dst} is reached with "
                                     f"different machine states ({seen[dst]} and {local})")
        for s, local in seen.items():
            if expected.get(s) != local:
                raise ValueError(f"model {self.cell_name!r}: supervisor state {s} stands for machine states "
                                 f"{expected.get(s)} but stepping the machines gives {local}")

    def _digest(self) -> str:
        blob = json.dumps({
            "supervisor": sorted(self.sup_next.items()), "sup_initial": self.sup_initial,
            "machines": {m: [self.local_initial[m], sorted(t.items())] for m, t in self.local_next.items()},
            "events": [[e.code, e.machine, e.controllable] for e in self.events.values()],
        }, default=list, sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]

    def allowed(self, state: int, machine: str) -> list[int]:
        return self._allowed.get(state, {}).get(machine, [])

    def event_name(self, code: int | None) -> str:
        ev = self.events.get(code) if code is not None else None
        return ev.name if ev else str(code)

    def describe(self, code: int) -> str:
        return f"{code} ({self.event_name(code)})"


@dataclass
class Record:
    """One journal entry: an accepted event, a halt, or a reset (all change the supervisor)."""

    supervisor_seq: int
    kind: str  # "event" | "halt" | "reset"
    machine: str
    seq: int
    event: int | None
    state: int  # supervisor state after
    mode: str  # mode after
    at: float
    reason: str = ""
    code: str = "accepted"
    submission_kind: str = ""  # "request" | "report" | "" for reset
    data: dict[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"supervisor_seq": self.supervisor_seq, "kind": self.kind, "machine": self.machine,
                "seq": self.seq, "event": self.event, "state": self.state, "mode": self.mode,
                "at": self.at, "reason": self.reason, "code": self.code,
                "submission_kind": self.submission_kind, "data": self.data}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Record":
        return cls(**d)

    def decision(self) -> Decision:
        # built from our own validated state: skip pydantic's validation on this hot path
        return Decision.model_construct(accepted=self.kind == "event", code=self.code, reason=self.reason,
                                        supervisor_seq=self.supervisor_seq, state=self.state)

    def decision_bytes(self) -> bytes:
        return decision_bytes(self.kind == "event", self.code, self.reason, self.supervisor_seq, self.state)


class MachineMemory:
    """What idempotency needs per machine: its last recorded seq and that decision.

    The decision is kept as the record it came from and built only when asked for (a
    retransmission, a snapshot): most decisions are never asked for again."""

    __slots__ = ("seq", "event", "kind", "_decision", "_record")

    def __init__(self, seq: int = 0, event: int | None = None, kind: str = "",
                 decision: Decision | None = None, record: Record | None = None) -> None:
        self.seq, self.event, self.kind, self._decision, self._record = seq, event, kind, decision, record

    @property
    def decision(self) -> Decision | None:
        if self._decision is None and self._record is not None:
            self._decision = self._record.decision()
        return self._decision

    def __eq__(self, other) -> bool:
        return isinstance(other, MachineMemory) and (self.seq, self.event, self.kind, self.decision) == \
            (other.seq, other.event, other.kind, other.decision)

    def __repr__(self) -> str:
        return f"MachineMemory(seq={self.seq}, event={self.event}, kind={self.kind!r}, decision={self.decision!r})"


class Outcome:
    """A decision, and the journal record that must be durable before it is sent (if any)."""

    __slots__ = ("_decision", "record")

    def __init__(self, decision: Decision | None = None, record: Record | None = None) -> None:
        self._decision, self.record = decision, record

    @property
    def decision(self) -> Decision:
        if self._decision is None:
            self._decision = self.record.decision()
        return self._decision

    @property
    def accepted(self) -> bool:
        return self._decision.accepted if self._decision is not None else self.record.kind == "event"

    def encode(self) -> bytes:
        """The reply's bytes (as `decision.encode()`; without pydantic when from a record)."""
        if self._decision is None:
            return self.record.decision_bytes()
        return self._decision.encode()


class RateLimiter:
    """Token bucket per machine: `rate` submissions per second, bursts up to `burst`.

    rate <= 0 disables the limit.  The clock is passed in so the logic stays testable.
    """

    def __init__(self, rate: float, burst: int) -> None:
        self.rate = float(rate)
        self.burst = max(1, int(burst))
        self._buckets: dict[str, tuple[float, float]] = {}

    def allow(self, machine: str, now: float) -> bool:
        if self.rate <= 0:
            return True
        tokens, last = self._buckets.get(machine, (float(self.burst), now))
        tokens = min(float(self.burst), tokens + (now - last) * self.rate)
        if tokens < 1.0:
            self._buckets[machine] = (tokens, now)
            return False
        self._buckets[machine] = (tokens - 1.0, now)
        return True

    def describe(self) -> str:
        return f"{self.rate:g} submissions/s, bursts of {self.burst}"


class Engine:
    """The supervisor's state and its decisions; every change goes through a `Record`."""

    def __init__(self, model: CompiledModel, clock=time.time) -> None:
        self.model = model
        self.clock = clock
        self.supervisor_seq = 0
        self.state = model.sup_initial
        self.locals = dict(model.local_initial)
        self.mode = "running"
        self.halt_reason = ""
        self.memory: dict[str, MachineMemory] = {m: MachineMemory() for m in model.machine_ids}
        self._last: tuple | None = None  # (supervisor_seq, kind, machine, event, name) of the last record
        self._enabled_cache: dict[tuple, dict[str, list[int]]] = {}

    @property
    def last_event(self) -> LastEvent | None:
        if self._last is None:
            return None
        seq, kind, machine, event, name = self._last
        return LastEvent(supervisor_seq=seq, kind=kind, machine=machine, event=event, name=name)

    # ------------------------------------------------------------------ decisions
    def deny(self, code: str, reason: str) -> Outcome:
        return Outcome(Decision(accepted=False, code=code, reason=reason,
                                supervisor_seq=self.supervisor_seq, state=self.state))

    def decide(self, machine: str, seq: int, event: int, kind: str,
               data: dict[str, Any] | None = None) -> Outcome:
        """Decide one well-formed submission of `machine`; applies it if accepted (or halting)."""
        m = self.model
        if machine not in self.memory:
            return self.deny("unknown_machine", f"unknown machine {machine!r} "
                             f"(machines of cell {m.cell_name!r}: {', '.join(m.machine_ids)})")
        mem = self.memory[machine]
        if seq == mem.seq and mem.decision is not None:
            if event == mem.event and kind == mem.kind:
                return Outcome(mem.decision)  # retransmission: the original decision, nothing applied
            return self.deny("seq_reused", f"seq {seq} of {machine} was already recorded for "
                             f"{mem.kind} {m.describe(mem.event)}, not {kind} {event}")
        if seq <= mem.seq:
            return self.deny("replay", f"replay refused: seq {seq} <= last recorded seq {mem.seq} of {machine}")
        info = m.events.get(event)
        if info is None:
            return self.deny("unknown_event", f"unknown event {event}: not an event of cell "
                             f"{m.cell_name!r} (events of {machine}: {self._events_of(machine)})")
        if info.machine != machine:
            return self.deny("foreign_event", f"event {m.describe(event)} belongs to {info.machine}, "
                             f"not to {machine} (events of {machine}: {self._events_of(machine)})")
        if kind == "request" and not info.controllable:
            return self.deny("wrong_kind", f"event {m.describe(event)} is uncontrollable: "
                             "send it as a report, not a request")
        if kind == "report" and info.controllable:
            return self.deny("wrong_kind", f"event {m.describe(event)} is controllable: "
                             "send it as a request, not a report")
        local = self.locals[machine]
        local_next = m.local_next[machine].get((local, event))
        if kind == "request":
            if self.mode == "halted":
                return self.deny("halted", f"refused: {self.halt_reason}")
            if local_next is None:
                return self.deny("not_possible", f"event {m.describe(event)} is not possible in "
                                 f"{machine}'s state {self._local_label(machine)}")
            sup_next = m.sup_next.get((self.state, event))
            if sup_next is None:
                return self.deny("disabled", f"event {m.describe(event)} is disabled by the supervisor "
                                 f"in state {self.state} (enabled now: {self._enabled_text()})")
            return self._accept(machine, seq, event, kind, sup_next, local_next, data)
        # an uncontrollable report: accepted whenever the plant allows it
        if local_next is None:
            why = (f"report {m.describe(event)} from {machine} is impossible in its state "
                   f"{self._local_label(machine)}: the plant model is violated")
            if self.mode == "halted":
                return self.deny("halted", f"refused: {why}; and already: {self.halt_reason}")
            return self._halt(machine, seq, event, kind, why, data)
        sup_next = m.sup_next.get((self.state, event))
        if sup_next is None:
            # cannot happen for a controllable supervisor in a reachable state; say so if it does
            why = (f"report {m.describe(event)} from {machine} is possible in its state "
                   f"{self._local_label(machine)} but the supervisor has no transition for it in "
                   f"state {self.state} (model inconsistency)")
            if self.mode == "halted":
                return self.deny("halted", f"refused: {why}; and already: {self.halt_reason}")
            return self._halt(machine, seq, event, kind, why, data)
        return self._accept(machine, seq, event, kind, sup_next, local_next, data)

    def reset(self, operator: str, reason: str = "") -> Record:
        """Operator reset: leave halted mode, supervisor and machines back to their initial state."""
        rec = Record(supervisor_seq=self.supervisor_seq + 1, kind="reset", machine="operator", seq=0,
                     event=None, state=self.model.sup_initial, mode="running", at=self.clock(),
                     reason=f"reset by {operator}" + (f": {reason}" if reason else ""), code="accepted")
        self.apply(rec)
        return rec

    def _accept(self, machine, seq, event, kind, sup_next, local_next, data) -> Outcome:
        rec = Record(supervisor_seq=self.supervisor_seq + 1, kind="event", machine=machine, seq=seq,
                     event=event, state=sup_next, mode=self.mode, at=self.clock(),
                     submission_kind=kind, data=data)
        self.apply(rec)
        return Outcome(None, rec)

    def _halt(self, machine, seq, event, kind, why, data) -> Outcome:
        rec = Record(supervisor_seq=self.supervisor_seq + 1, kind="halt", machine=machine, seq=seq,
                     event=event, state=self.state, mode="halted", at=self.clock(),
                     reason=f"{why}; supervisor halted, every controllable event disabled until "
                            "an operator runs `overseer supervisor reset`",
                     code="halted", submission_kind=kind, data=data)
        self.apply(rec)
        return Outcome(None, rec)

    # ------------------------------------------------------------------ replay
    def apply(self, rec: Record) -> None:
        """Apply one record (fresh, or replayed from the journal), checking it fits the model.

        Its decision is what a retransmission of its seq gets back (`memory`)."""
        m = self.model
        if rec.supervisor_seq != self.supervisor_seq + 1:
            raise ModelMismatch(f"journal entry {rec.supervisor_seq} follows entry {self.supervisor_seq}")
        if rec.kind == "event":
            sup_next = m.sup_next.get((self.state, rec.event))
            local_next = m.local_next.get(rec.machine, {}).get((self.locals.get(rec.machine, -1), rec.event))
            if sup_next is None or local_next is None or sup_next != rec.state:
                raise ModelMismatch(
                    f"journal entry {rec.supervisor_seq} ({rec.machine} event {rec.event} -> state "
                    f"{rec.state}) does not replay from supervisor state {self.state}: the journal was "
                    "written for another model, or is corrupted")
            self.state = sup_next
            self.locals[rec.machine] = local_next
        elif rec.kind == "halt":
            if rec.machine not in self.memory:
                raise ModelMismatch(f"journal entry {rec.supervisor_seq}: unknown machine {rec.machine!r}")
            self.mode = "halted"
            self.halt_reason = rec.reason
        elif rec.kind == "reset":
            self.state = m.sup_initial
            self.locals = dict(m.local_initial)
            self.mode = "running"
            self.halt_reason = ""
        else:
            raise ModelMismatch(f"journal entry {rec.supervisor_seq}: unknown kind {rec.kind!r}")
        self.supervisor_seq = rec.supervisor_seq
        if rec.kind != "reset":
            self.memory[rec.machine] = MachineMemory(rec.seq, rec.event, rec.submission_kind, record=rec)
        name = m.event_name(rec.event) if rec.kind == "event" else rec.kind
        self._last = (rec.supervisor_seq, rec.kind, rec.machine, rec.event, name)

    # ------------------------------------------------------------------ snapshots
    def snapshot(self) -> dict[str, Any]:
        return {
            "supervisor_seq": self.supervisor_seq, "state": self.state, "locals": dict(self.locals),
            "mode": self.mode, "halt_reason": self.halt_reason,
            "memory": {k: [v.seq, v.event, v.kind, v.decision.model_dump() if v.decision else None]
                       for k, v in self.memory.items()},
            "last_event": self.last_event.model_dump() if self.last_event else None,
        }

    def restore(self, snap: dict[str, Any]) -> None:
        m = self.model
        if set(snap["locals"]) != set(m.machine_ids):
            raise ModelMismatch(f"snapshot machines {sorted(snap['locals'])} != model machines {sorted(m.machine_ids)}")
        self.supervisor_seq = int(snap["supervisor_seq"])
        self.state = int(snap["state"])
        self.locals = {k: int(v) for k, v in snap["locals"].items()}
        self.mode = snap["mode"]
        self.halt_reason = snap["halt_reason"]
        self.memory = {k: MachineMemory(s, e, kd, Decision.model_validate(d) if d else None)
                       for k, (s, e, kd, d) in snap["memory"].items()}
        le = snap["last_event"]
        self._last = (le["supervisor_seq"], le["kind"], le["machine"], le["event"], le["name"]) if le else None

    # ------------------------------------------------------------------ views
    def enabled(self) -> dict[str, list[int]]:
        """Per machine, the events accepted now (a fresh dict; see `_enabled_now` for the cached one)."""
        return {k: list(v) for k, v in self._enabled_now().items()}

    def _enabled_now(self) -> dict[str, list[int]]:
        """`enabled`, cached per (state, machine states, mode): the same few combinations recur
        on every cycle, and the state view is built after every decision.  Do not mutate."""
        key = (self.state, tuple(self.locals.values()), self.mode)
        hit = self._enabled_cache.get(key)
        if hit is not None:
            return hit
        if len(self._enabled_cache) > 4096:
            self._enabled_cache.clear()
        out = self._enabled_cache[key] = self._compute_enabled()
        return out

    def _compute_enabled(self) -> dict[str, list[int]]:
        out = {}
        for mid in self.model.machine_ids:
            evs = self.model.allowed(self.state, mid)
            local = self.locals[mid]
            tab = self.model.local_next[mid]
            evs = [e for e in evs if (local, e) in tab]
            if self.mode == "halted":
                evs = [e for e in evs if not self.model.events[e].controllable]
            out[mid] = evs
        return out

    def view(self) -> SupervisorState:
        m = self.model
        return SupervisorState(
            cell=m.cell_name, model=m.digest, seq=self.supervisor_seq, state=self.state,
            machines=dict(self.locals),
            machine_states={k: m.local_names[k][v] for k, v in self.locals.items()},
            enabled=self.enabled(), seqs={k: v.seq for k, v in self.memory.items()},
            mode=self.mode, reason=self.halt_reason, last_event=self.last_event)

    def view_bytes(self) -> bytes:
        """`view().encode()` without pydantic (built after every decision, before its reply:
        a state query must never show a state older than a decision already sent).  Tests
        check both give the same bytes."""
        m = self.model
        locals_ = self.locals
        le = self._last
        return msgpack.packb({
            "v": PROTOCOL_VERSION, "cell": m.cell_name, "model": m.digest, "seq": self.supervisor_seq,
            "state": self.state, "machines": locals_,
            "machine_states": {k: m.local_names[k][v] for k, v in locals_.items()},
            "enabled": self._enabled_now(), "seqs": {k: v.seq for k, v in self.memory.items()},
            "mode": self.mode, "reason": self.halt_reason,
            "last_event": None if le is None else {"supervisor_seq": le[0], "kind": le[1], "machine": le[2],
                                                   "event": le[3], "name": le[4]},
        }, use_bin_type=True)

    def _local_label(self, machine: str) -> str:
        s = self.locals[machine]
        return f"{s} ({self.model.local_names[machine][s]})"

    def _events_of(self, machine: str) -> str:
        return ", ".join(str(e.code) for e in self.model.events.values() if e.machine == machine)

    def _enabled_text(self) -> str:
        parts = [f"{k}: {v}" for k, v in self.enabled().items() if v]
        return "; ".join(parts) or "none"
