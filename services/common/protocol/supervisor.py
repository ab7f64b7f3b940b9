"""Messages of the supervisor: submissions, decisions, its state, its log, operator actions.

A machine's identity is the `{machine}` segment of the key it queries, never a payload
field (access control on key expressions then keeps one machine from speaking for
another).  `seq` is the machine's own submission counter: strictly increasing, one new
value per submission.  Resending the same `seq` is a retransmission: if the supervisor had
recorded a decision for it, the original decision comes back and nothing is applied
again; a `seq` below the last recorded one is refused as a replay.  A denied request is
not recorded (it changed nothing), so resending its `seq` simply asks again.
"""

from __future__ import annotations

from typing import ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, JsonValue

from services.common.wire import Message

#: reason codes of a Decision (machine-readable; `reason` is the human-readable detail)
DECISION_CODES = {
    "accepted": "the event was recorded durably and applied",
    "disabled": "the supervisor does not enable this controllable event in its current state",
    "not_possible": "the event is not possible in the machine's current local state",
    "halted": "the supervisor is halted (a report the plant model does not allow); an operator must reset it",
    "replay": "seq is below the last recorded seq of this machine",
    "seq_reused": "seq was already recorded for a different event or kind",
    "wrong_kind": "a controllable event sent as a report, or an uncontrollable one as a request",
    "unknown_machine": "the last key segment is not a machine of this cell",
    "unknown_event": "the event code is not an event of this cell",
    "foreign_event": "the event belongs to another machine",
    "bad_payload": "undecodable bytes, schema violation, unsupported version or payload over 64 KiB",
    "rate_limited": "this machine sent more submissions than its rate limit allows",
}

DecisionCode = Literal[
    "accepted", "disabled", "not_possible", "halted", "replay", "seq_reused", "wrong_kind",
    "unknown_machine", "unknown_event", "foreign_event", "bad_payload", "rate_limited",
]


class EventSubmission(Message):
    """A machine asks for a controllable event (`request`) or reports an uncontrollable one."""

    KEY: ClassVar[str] = "overseer/{cell}/supervisor/event/{machine}"

    seq: int = Field(ge=1, le=2**62, description="the machine's submission counter, strictly increasing")
    event: int = Field(ge=0, le=2**31, description="event code (TCT convention: odd = controllable)")
    kind: Literal["request", "report"] = Field(
        description="`request` for a controllable event, `report` for an uncontrollable one")
    data: dict[str, JsonValue] | None = Field(
        default=None, description="optional JSON-like context (e.g. simulation time), copied into the log")


class Decision(Message):
    """The supervisor's answer to one submission (sent only after the journal commit)."""

    KEY: ClassVar[str] = "overseer/{cell}/supervisor/event/{machine}"

    accepted: bool
    code: DecisionCode = Field(description="machine-readable reason, see DECISION_CODES")
    reason: str = Field(default="", description="human-readable reason; empty when accepted")
    supervisor_seq: int = Field(ge=0, description="journal position of this decision "
                                "(accepted: the entry of this event; denied: the last recorded entry)")
    state: int = Field(description="supervisor state after the decision")


class LastEvent(BaseModel):
    """The most recent journal entry that changed the supervisor."""

    model_config = ConfigDict(extra="forbid")

    supervisor_seq: int
    kind: Literal["event", "halt", "reset"]
    machine: str
    event: int | None
    name: str


class SupervisorState(Message):
    """The supervisor's committed state: queryable, and published after every change."""

    KEY: ClassVar[str] = "overseer/{cell}/supervisor/state"

    cell: str
    model: str = Field(description="digest of the model the supervisor enforces")
    seq: int = Field(ge=0, description="supervisor_seq of the last journal entry")
    state: int = Field(description="state of the synthesized supervisor")
    machines: dict[str, int] = Field(description="local state of every machine")
    machine_states: dict[str, str] = Field(description="name of every machine's local state")
    enabled: dict[str, list[int]] = Field(
        description="per machine, the events the supervisor would accept now "
                    "(controllable requests it grants and uncontrollable reports the plant allows; "
                    "no controllable event while halted)")
    seqs: dict[str, int] = Field(description="last recorded seq of every machine (a restarted machine "
                                 "continues above it)")
    mode: Literal["running", "halted"]
    reason: str = Field(default="", description="why the supervisor is halted")
    last_event: LastEvent | None = None


class LogEntry(Message):
    """One journal entry: published per accepted event (and per halt or reset)."""

    KEY: ClassVar[str] = "overseer/{cell}/supervisor/log"

    supervisor_seq: int = Field(ge=1, description="position in the journal, gapless from 1")
    kind: Literal["event", "halt", "reset"] = Field(
        default="event", description="`event`: an accepted event; `halt`: a report the plant does not "
        "allow halted the supervisor; `reset`: an operator reset it to its initial state")
    machine: str = Field(description="machine id (`operator` for a reset)")
    seq: int = Field(ge=0, description="the machine's submission seq (0 for a reset)")
    event: int | None = Field(description="event code (None for a reset)")
    name: str = Field(description="event name, or what happened")
    state: int = Field(description="supervisor state after this entry")
    mode: Literal["running", "halted"]
    at: float = Field(description="wall-clock time of the decision, Unix seconds")
    data: dict[str, JsonValue] | None = None


class LogPage(Message):
    """Reply to `log?since=N[;limit=M]`: entries with supervisor_seq > N, in order."""

    KEY: ClassVar[str] = "overseer/{cell}/supervisor/log?since={N};limit={M}"

    entries: list[LogEntry]
    last: int = Field(description="supervisor_seq of the last entry in the journal")
    complete: bool = Field(description="false if `limit` cut the page; ask again with since=entries[-1]")


class AdminRequest(Message):
    """An operator action on the supervisor (queryable `admin`)."""

    KEY: ClassVar[str] = "overseer/{cell}/supervisor/admin"

    action: Literal["reset"] = Field(
        description="`reset`: leave halted mode; the supervisor and every machine return to their "
                    "initial state (the operator has put the cell back there)")
    operator: str = Field(default="operator", max_length=64)
    reason: str = Field(default="", max_length=1000)


class AdminReply(Message):
    """The supervisor's answer to an AdminRequest (after the journal commit)."""

    KEY: ClassVar[str] = "overseer/{cell}/supervisor/admin"

    accepted: bool
    reason: str = ""
    supervisor_seq: int
    state: int
    mode: Literal["running", "halted"]


MESSAGES = [EventSubmission, Decision, SupervisorState, LogEntry, LogPage, AdminRequest, AdminReply]

PROTOCOL_NOTES = """
**Exchanges.**

| key | who serves | who uses | payloads |
|---|---|---|---|
| `overseer/{cell}/supervisor/event/{machine}` | supervisor (queryable `event/*`) | machine `{machine}` (query) | `EventSubmission` -> `Decision` |
| `overseer/{cell}/supervisor/state` | supervisor (queryable, and a publication after every commit that changed it) | anyone (query, subscribe) | `SupervisorState` |
| `overseer/{cell}/supervisor/log` | supervisor (publication per journal entry) | anyone (subscribe) | `LogEntry` |
| `overseer/{cell}/supervisor/log?since=N;limit=M` | supervisor (queryable) | anyone (query) | -> `LogPage` (entries with supervisor_seq > N; default limit 200, max 1000; error reply on bad parameters) |
| `overseer/{cell}/supervisor/admin` | supervisor (queryable) | operator (`overseer supervisor reset`) | `AdminRequest` -> `AdminReply` |
| `overseer/{cell}/alive/supervisor` | supervisor (liveliness token) | anyone (liveliness get/subscribe) | - |

**Rules of a decision.**

- The machine is the LAST key segment; a wildcard or unknown segment is `unknown_machine`.
- A controllable `request` is granted only if the event is the machine's, possible in its
  local state, and enabled by the supervisor S = SUPCON(G, E) in its current state.
- An uncontrollable `report` is accepted whenever the plant allows it; if the plant model
  does not, the supervisor enters mode `halted` (no controllable event is granted; the
  reply is `accepted: false, code: halted` with the reason) until `overseer supervisor
  reset` returns the cell to its initial state.
- The reply is sent only after the decision is committed to the journal (fsync).  With
  no reply (timeout), a machine must not act; it may resend the same seq.
- `seq`: per machine, strictly increasing.  A resent seq that was recorded returns the
  original Decision and applies nothing; a lower seq is `replay`; a recorded seq reused
  for another event is `seq_reused`.  Denials are not recorded, so a denied seq may be
  asked again.  `SupervisorState.seqs` tells a restarted machine where to continue.
- Each machine has a rate limit (token bucket, default 200/s, bursts of 100).
- `state` publications coalesce: one per group commit (the intermediate states of one
  commit are in the log).
- How to submit (what `SupervisorClient` does): a querier with congestion control BLOCK
  (a submission is never dropped on a busy link; the reply takes the query's QoS) and
  *not* express, so that submissions and replies that queue up share transmission frames
  (a lone one still leaves at once); several in flight per machine are fine, answered in
  order of arrival.

**Decision codes** (`Decision.code`):

""" + "\n".join(["| code | meaning |", "|---|---|"] + [f"| `{k}` | {v} |" for k, v in DECISION_CODES.items()])
