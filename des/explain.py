"""Why a supervisor disables an event, and why a synthesis fails: shortest witnesses.

SUPCON tells *what* is disabled; an engineer changing a model needs *why*.  For a plant
G and a specification E, `Explainer` replays the synthesis on the product G x E and
records why each excluded state was excluded:

- ``violation``: an uncontrollable event the plant can do there is forbidden by E
  (or leads, by uncontrollable events only, to such a state);
- ``blocking``: from there no marked state can be reached without an excluded step.

A controllable event σ disabled in supervisor state x is then explained by one of

- ``spec``: E itself forbids σ after the string that leads to x (the specification
  components that forbid it are named);
- ``violation``: after σ the plant can, by uncontrollable events alone (which no
  supervisor can prevent), reach an uncontrollable event that E forbids -- the
  shortest such string is given;
- ``blocking``: after σ (and the shortest uncontrollable string) the cell reaches a
  state from which it can no longer complete its task (reach a marked state) without
  passing an excluded state.

For an empty supervisor the same reasoning applies to the initial state, giving a
shortest counterexample; `blocking_string` gives the shortest string into a blocking
state of any automaton (a blocking specification, or G x E before control).

Results carry event codes and names and print readably.  The replay builds the
product and the fixpoint on arrays; each explanation walks the product only as far as
its witness (Python), so thousands of explanations per second on models a person reads.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from des._engine import bfs_mask
from des.automaton import Automaton

__all__ = ["Step", "Explanation", "Explainer", "blocking_string"]


@dataclass(frozen=True)
class Step:
    """One event of a string: code, name (if known), controllability."""

    code: int
    name: str | None
    controllable: bool

    def __str__(self) -> str:
        return f"{self.code} ({self.name})" if self.name else str(self.code)


def _fmt(steps) -> str:
    """Event codes of a string: Steps or ints."""
    return " ".join(str(getattr(s, "code", s)) for s in steps) if steps else "(empty string)"


@dataclass(frozen=True)
class Explanation:
    """Why `event` is disabled in supervisor `state` (or why the supervisor is empty).

    - `prefix`: a shortest string from the initial state to `state`;
    - `string`: what happens after `event` -- uncontrollable events only; for a
      ``violation`` its last step is the uncontrollable event the specification forbids;
    - `specs`: the specification components that forbid the last event (``spec`` and
      ``violation``), when they were given;
    - `end_state`: the plant state (name) where the explanation ends.
    """

    kind: str  # "spec" | "violation" | "blocking" | "allowed"
    state: int | None
    event: Step | None
    prefix: tuple[Step, ...] = ()
    string: tuple[Step, ...] = ()
    specs: tuple[str, ...] = ()
    end_state: str | None = None
    absolute: bool = False  # blocking: no marked state is reachable at all from there

    @property
    def codes(self) -> list[int]:
        """The whole witness as event codes: prefix, event, string."""
        return [s.code for s in self.prefix] + ([self.event.code] if self.event else []) \
            + [s.code for s in self.string]

    def brief(self) -> str:
        """One line, for listings of control data."""
        by = ", ".join(self.specs) if self.specs else "the specification"
        verb = "forbid" if len(self.specs) > 1 else "forbids"
        if self.kind == "spec":
            return f"forbidden by {by}"
        if self.kind == "allowed":
            return "not required by the specification (this supervisor is stricter than SUPCON's)"
        tail = self.string
        if self.kind == "violation":
            unc, bad = tail[:-1], tail[-1]
            path = f"then uncontrollable {_fmt(unc)}, " if unc else "then "
            return f"{path}uncontrollable {bad} could follow, which {by} {verb}"
        path = f"then uncontrollable {_fmt(tail)}: " if tail else ""
        what = "deadlock, no marked state reachable" if self.absolute else \
            "blocking, every way to a marked state passes a forbidden step"
        return f"{path}{what}" + (f" ({self.end_state})" if self.end_state else "")

    def __str__(self) -> str:
        if self.event is None:
            head = "The supervisor is empty: from the initial state"
            if self.kind == "violation":
                unc, bad = self.string[:-1], self.string[-1]
                by = f" (forbidden by {', '.join(self.specs)})" if self.specs else ""
                return (f"{head}, the uncontrollable string {_fmt(unc)} leads to a state where "
                        f"the uncontrollable event {bad} can occur{by}; no supervisor can "
                        f"prevent it.  Counterexample: {_fmt(self.string)}")
            return (f"{head}, after the uncontrollable string {_fmt(self.string)} the cell "
                    f"cannot reach a marked state"
                    + (" at all" if self.absolute else " without a forbidden step")
                    + (f" ({self.end_state})" if self.end_state else "") + ".")
        where = f"In supervisor state {self.state} (reached by {_fmt(self.prefix)}), " \
                f"{self.event} is disabled: "
        if self.kind == "spec":
            by = ", ".join(self.specs) if self.specs else "the specification"
            verb = "forbid" if len(self.specs) > 1 else "forbids"
            return where + f"{by} {verb} it after this string."
        if self.kind == "allowed":
            return where + "the specification would allow it (SUPCON does not disable it)."
        if self.kind == "violation":
            unc, bad = self.string[:-1], self.string[-1]
            verb = "forbid" if len(self.specs) > 1 else "forbids"
            by = f", which {', '.join(self.specs)} {verb}" if self.specs else \
                ", which the specification forbids"
            mid = f" the uncontrollable string {_fmt(unc)} and then" if unc else ""
            return (where + f"after it,{mid} the uncontrollable event {bad} can occur{by}; "
                    f"no supervisor can prevent uncontrollable events, so {self.event.code} "
                    f"must be prevented.  Witness: {_fmt(self.codes)}")
        mid = f" and the uncontrollable string {_fmt(self.string)}" if self.string else ""
        return (where + f"after it{mid} the cell is in a state"
                + (f" ({self.end_state})" if self.end_state else "")
                + (" from which no marked state can be reached at all (within what "
                   "the specification allows)" if self.absolute else
                   " from which every way to a marked state passes a forbidden step")
                + f" (blocking).  Witness: {_fmt(self.codes)}")


class Explainer:
    """Replays SUPCON(plant, spec) on G x E and explains its decisions.

    `specs` (optional): the specification components whose MEET is `spec`, by name, to
    say which one forbids an event.  `supervisor` (optional): the supervisor to explain;
    its states are matched to product states by the strings that reach them.

    The product and the fixpoint are computed on arrays (des.meet, numpy); the queries
    walk the product state by state, only as far as the witness they look for.
    """

    def __init__(self, plant: Automaton, spec: Automaton, *,
                 specs: Mapping[str, Automaton] | None = None,
                 supervisor: Automaton | None = None):
        self.plant = plant
        self.spec = spec
        self.components = dict(specs or {})
        self.ctrl = set(plant.controllable) | (set(spec.controllable) - set(plant.alphabet))
        self.names = {**spec.event_names, **plant.event_names}
        self._product()
        self._fixpoint()
        self.supervisor = supervisor
        self._sup_map: list[int] | None = None

    # ------------------------------------------------------------ helpers
    def step(self, code: int) -> Step:
        return Step(int(code), self.names.get(int(code)), int(code) in self.ctrl)

    def _plant_name(self, q: int) -> str | None:
        g = int(self.pairs[q, 0])
        if self.plant.state_names is not None:
            return self.plant.state_names[g]
        return f"plant state {g}"

    # ------------------------------------------------------------ product
    def _product(self) -> None:
        """P = G x E (MEET: an event of G that E does not know cannot happen) and, for
        each product state, the first uncontrollable event G allows but P does not."""
        G, E = self.plant, self.spec
        if not G.n_states or not E.n_states:
            self.P = Automaton.empty()
            self.pairs = np.zeros((0, 2), dtype=np.int64)
            self.violation = np.zeros(0, dtype=np.int64)
            return
        from des.product import meet

        self.P, self.pairs = meet(G, E, with_states=True)
        n = self.P.n_states
        viol = np.full(n, -1, dtype=np.int64)
        g = self.pairs[:, 0]
        for u in sorted(set(G.alphabet) - self.ctrl, reverse=True):  # lowest code wins
            possible = G.successors(u)[g] >= 0
            allowed = self.P.successors(u) >= 0
            viol[possible & ~allowed] = u
        self.violation = viol

    @property
    def n_product(self) -> int:
        """Number of reachable states of G x E."""
        return self.P.n_states

    def _fixpoint(self) -> None:
        """SUPCON's fixpoint on the product, remembering which states are causes.

        `bad` ends as the excluded states; among them `self.violation >= 0` (an
        uncontrollable event E forbids) and `self.blocked` (no marked state reachable
        among the states still in when it was excluded) are the causes; every other
        excluded state has an uncontrollable transition into an excluded state.
        """
        P = self.P
        n = P.n_states
        src, ev, dst = (P.transitions[:, k] for k in range(3))
        unc = ~np.isin(ev, np.fromiter(self.ctrl, dtype=np.int64, count=len(self.ctrl)))
        back_unc = _csr(n, dst[unc], src[unc])
        back_all = _csr(n, dst, src)
        bad = self.violation >= 0
        blocked = np.zeros(n, dtype=bool)
        while True:
            bad = _closure(back_unc, bad)
            co = _closure(back_all, P.marked_mask & ~bad, allowed=~bad)
            newly = ~bad & ~co
            if not newly.any():
                break
            blocked |= newly
            bad |= newly
        self.bad = bad
        self.blocked = blocked
        self._fwd = _csr(n, src, dst, ev)
        self._fwd_unc = _csr(n, src[unc], dst[unc], ev[unc])

    @property
    def good(self) -> frozenset:
        """Product states SUPCON keeps (empty when the initial state is excluded)."""
        if not self.P.n_states or self.bad[0]:
            return frozenset()
        return frozenset(np.flatnonzero(~self.bad).tolist())

    # ------------------------------------------------------- supervisor map
    def _map_supervisor(self) -> list[int]:
        """Product state of every supervisor state (and a BFS tree for the prefixes)."""
        if self._sup_map is not None:
            return self._sup_map
        S = self.supervisor
        if S is None:
            raise ValueError("no supervisor given to explain")
        m = [-1] * S.n_states
        parent: list[tuple[int, int] | None] = [None] * S.n_states
        if S.n_states and self.P.n_states:
            m[S.initial] = 0
            queue = deque([S.initial])
            rows = S.transitions.tolist()
            ptr = S.indptr.tolist()
            while queue:
                x = queue.popleft()
                for _, e, y in rows[ptr[x]:ptr[x + 1]]:
                    q = self.P.next_state(m[x], e)
                    if q is None:
                        raise ValueError(f"the supervisor's event {e} in state {x} is not in "
                                         f"L(G) ∩ L(E): not a supervisor of this plant/spec")
                    if m[y] < 0:
                        m[y] = q
                        parent[y] = (x, e)
                        queue.append(y)
        self._sup_map = m
        self._sup_parent = parent
        return m

    def _prefix(self, state: int) -> list[int]:
        """Shortest string of the supervisor from its initial state to `state`."""
        self._map_supervisor()
        out = []
        cur = state
        while self._sup_parent[cur] is not None:
            cur, ev = self._sup_parent[cur]
            out.append(ev)
        return out[::-1]

    # ------------------------------------------------------------- queries
    def disabled(self, state: int) -> list[int]:
        """Controllable events the plant allows in supervisor `state` but it disables."""
        m = self._map_supervisor()
        g = int(self.pairs[m[state], 0])
        allowed = set(self.supervisor.enabled(state))
        return [ev for ev in self.plant.enabled(g) if ev in self.ctrl and ev not in allowed]

    def control_data(self) -> dict[int, list[int]]:
        """TCT's CONDAT: supervisor state -> disabled controllable events (non-empty)."""
        m = self._map_supervisor()
        out = {}
        for x in range(len(m)):
            d = self.disabled(x)
            if d:
                out[x] = d
        return out

    def why(self, state: int, event: int) -> Explanation:
        """Why the supervisor disables controllable `event` in `state`."""
        m = self._map_supervisor()
        if not 0 <= state < len(m):
            raise ValueError(f"supervisor state {state} out of range 0..{len(m) - 1}")
        event = int(event)
        q = m[state]
        g = int(self.pairs[q, 0])
        if self.plant.next_state(g, event) is None:
            raise ValueError(f"the plant cannot do event {event} in supervisor state {state} "
                             f"({self._plant_name(q)}): nothing to disable")
        if self.supervisor.next_state(state, event) is not None:
            raise ValueError(f"event {event} is enabled in supervisor state {state}")
        prefix = self._prefix(state)
        steps = tuple(self.step(e) for e in prefix)
        nxt = self.P.next_state(q, event)
        if nxt is None:
            return Explanation("spec", state, self.step(event), steps,
                               specs=self._blame(prefix, event),
                               end_state=self._plant_name(q))
        if not self.bad[nxt]:
            return Explanation("allowed", state, self.step(event), steps,
                               end_state=self._plant_name(nxt))
        kind, string, end = self._witness(nxt)
        blame = self._blame(prefix + [event] + string[:-1], string[-1]) \
            if kind == "violation" else ()
        return Explanation(kind, state, self.step(event), steps,
                           tuple(self.step(e) for e in string), blame,
                           self._plant_name(end), absolute=self._absolute(end, kind))

    def explain_all(self) -> dict[int, list[Explanation]]:
        """An explanation for every disabled event of the control data."""
        return {x: [self.why(x, ev) for ev in evs] for x, evs in self.control_data().items()}

    def empty(self) -> Explanation | None:
        """Why SUPCON(G, E) is empty (a shortest counterexample); None if it is not."""
        if self.P.n_states and not self.bad[0]:
            return None
        if not self.P.n_states:
            return Explanation("blocking", None, None, absolute=True,
                               end_state="the plant or the specification has no states")
        kind, string, end = self._witness(0)
        blame = self._blame(string[:-1], string[-1]) if kind == "violation" else ()
        return Explanation(kind, None, None, (), tuple(self.step(e) for e in string), blame,
                           self._plant_name(end), absolute=self._absolute(end, kind))

    def blocking(self) -> list[Step] | None:
        """Shortest string of G x E into a state that cannot reach a marked state.

        None when G x E is nonblocking (the specification never blocks the plant).
        """
        path = blocking_string(self.P)
        return None if path is None else [self.step(s.code) for s in path]

    # ------------------------------------------------------------ internals
    def _witness(self, start: int):
        """Shortest uncontrollable string from an excluded state to its cause."""
        ptr, nbr, lab = self._fwd_unc
        parent: dict[int, tuple[int, int] | None] = {start: None}
        queue = deque([start])
        found = None
        while queue:
            q = queue.popleft()
            if self.violation[q] >= 0 or self.blocked[q]:
                found = q
                break
            for k in range(ptr[q], ptr[q + 1]):
                d = int(nbr[k])
                if self.bad[d] and d not in parent:
                    parent[d] = (q, int(lab[k]))
                    queue.append(d)
        if found is None:  # cannot happen for an excluded state; be explicit if it does
            raise RuntimeError(f"no cause found for excluded product state {start}")
        string = []
        cur = found
        while parent[cur] is not None:
            q, ev = parent[cur]
            string.append(ev)
            cur = q
        string.reverse()
        if self.violation[found] >= 0:
            return "violation", string + [int(self.violation[found])], found
        return "blocking", string, found

    def _absolute(self, q: int, kind: str) -> bool:
        """Blocking with no marked state reachable at all from `q` in G x E."""
        if kind != "blocking":
            return False
        seeds = np.zeros(self.P.n_states, dtype=bool)
        seeds[q] = True
        ptr, nbr, _ = self._fwd
        return not (_closure((ptr, nbr), seeds) & self.P.marked_mask).any()

    def _blame(self, string: list[int], event: int) -> tuple[str, ...]:
        """The specification components that do not allow `event` after `string`."""
        out = []
        for name, comp in self.components.items():
            if not comp.n_states:
                out.append(name)
                continue
            s = comp.initial
            ok = True
            for ev in string:
                nxt = comp.next_state(s, ev)
                if nxt is None:
                    ok = False
                    break
                s = nxt
            if ok and comp.next_state(s, event) is None:
                out.append(name)
        return tuple(out)


def _csr(n: int, src: np.ndarray, dst: np.ndarray, labels: np.ndarray | None = None):
    """Adjacency of `n` nodes as (indptr, neighbours[, labels]), sorted by source."""
    order = np.argsort(src, kind="stable")
    ptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(src, minlength=n), out=ptr[1:])
    if labels is None:
        return ptr, dst[order]
    return ptr, dst[order], labels[order]


def _closure(adj, seeds: np.ndarray, allowed: np.ndarray | None = None) -> np.ndarray:
    """Nodes reachable from the `seeds` mask along `adj` (staying in `allowed`; the
    seeds themselves are kept)."""
    return bfs_mask(adj[0], adj[1], np.flatnonzero(seeds), allowed, keep_sources=True)


def _blocking(n: int, init: int, succ: list[dict[int, int]], marked: list[bool]):
    if n == 0:
        return None
    pred: list[list[int]] = [[] for _ in range(n)]
    for q in range(n):
        for d in succ[q].values():
            pred[d].append(q)
    co = [False] * n
    queue = deque(q for q in range(n) if marked[q])
    for q in queue:
        co[q] = True
    while queue:
        d = queue.popleft()
        for q in pred[d]:
            if not co[q]:
                co[q] = True
                queue.append(q)
    parent: dict[int, tuple[int, int] | None] = {init: None}
    queue = deque([init])
    while queue:
        q = queue.popleft()
        if not co[q]:
            out = []
            while parent[q] is not None:
                x, ev = parent[q]
                out.append(ev)
                q = x
            return out[::-1]
        for ev, d in sorted(succ[q].items()):
            if d not in parent:
                parent[d] = (q, ev)
                queue.append(d)
    return None


def blocking_string(a: Automaton) -> list[Step] | None:
    """Shortest string of `a` into a reachable state that cannot reach a marked state.

    None when `a` is nonblocking.  Use it on a specification, or on MEET(G, E).
    """
    succ: list[dict[int, int]] = [dict() for _ in range(a.n_states)]
    for s, e, d in a.transitions:
        succ[int(s)][int(e)] = int(d)
    marked = [False] * a.n_states
    for s in a.marked:
        marked[int(s)] = True
    path = _blocking(a.n_states, a.initial, succ, marked)
    if path is None:
        return None
    ctrl = set(a.controllable)
    return [Step(e, a.event_names.get(e), e in ctrl) for e in path]
