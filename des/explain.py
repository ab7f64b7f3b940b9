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

Results carry event codes and names and print readably.  The replay is plain Python
over the product's reachable part: meant for models a person reads (thousands to a
few hundred thousand product states), not for the benchmark sizes.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Mapping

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


@dataclass
class _Product:
    pairs: list[tuple[int, int]] = field(default_factory=list)
    succ: list[dict[int, int]] = field(default_factory=list)
    marked: list[bool] = field(default_factory=list)
    violations: list[list[int]] = field(default_factory=list)  # forbidden uncontrollable


class Explainer:
    """Replays SUPCON(plant, spec) on G x E and explains its decisions.

    `specs` (optional): the specification components whose MEET is `spec`, by name, to
    say which one forbids an event.  `supervisor` (optional): the supervisor to explain;
    its states are matched to product states by the strings that reach them.
    """

    def __init__(self, plant: Automaton, spec: Automaton, *,
                 specs: Mapping[str, Automaton] | None = None,
                 supervisor: Automaton | None = None):
        self.plant = plant
        self.spec = spec
        self.components = dict(specs or {})
        self.ctrl = set(plant.controllable) | (set(spec.controllable) - set(plant.alphabet))
        self.names = {**spec.event_names, **plant.event_names}
        self.p = self._product()
        self.reason: dict[int, tuple] = {}  # excluded product state -> reason
        self.good = self._fixpoint()
        self.supervisor = supervisor
        self._sup_map: list[int] | None = None

    # ------------------------------------------------------------ helpers
    def step(self, code: int) -> Step:
        return Step(int(code), self.names.get(int(code)), int(code) in self.ctrl)

    def _plant_name(self, p: int) -> str | None:
        g = self.p.pairs[p][0]
        if self.plant.state_names is not None:
            return self.plant.state_names[g]
        return f"plant state {g}"

    @staticmethod
    def _succ_dicts(a: Automaton) -> list[dict[int, int]]:
        out: list[dict[int, int]] = [dict() for _ in range(a.n_states)]
        for s, e, d in a.transitions:
            out[int(s)][int(e)] = int(d)
        return out

    # ------------------------------------------------------------ product
    def _product(self) -> _Product:
        p = _Product()
        G, E = self.plant, self.spec
        if not G.n_states or not E.n_states:
            return p
        gs, es = self._succ_dicts(G), self._succ_dicts(E)
        self._gs = gs
        gm, em = set(int(x) for x in G.marked), set(int(x) for x in E.marked)
        index = {(G.initial, E.initial): 0}
        p.pairs.append((G.initial, E.initial))
        queue = deque([0])
        while queue:
            q = queue.popleft()
            g, e = p.pairs[q]
            succ: dict[int, int] = {}
            viol: list[int] = []
            for ev in sorted(gs[g]):
                e2 = es[e].get(ev)
                if e2 is None:
                    if ev not in self.ctrl:
                        viol.append(ev)
                    continue
                key = (gs[g][ev], e2)
                if key not in index:
                    index[key] = len(p.pairs)
                    p.pairs.append(key)
                    queue.append(index[key])
                succ[ev] = index[key]
            p.succ.append(succ)
            p.violations.append(viol)
            p.marked.append(g in gm and e in em)
        return p

    def _fixpoint(self) -> set[int]:
        """SUPCON's fixpoint on the product, remembering why each state went."""
        p = self.p
        n = len(p.pairs)
        alive = [True] * n
        pred: list[list[tuple[int, int]]] = [[] for _ in range(n)]
        for q in range(n):
            for ev, d in p.succ[q].items():
                pred[d].append((q, ev))
        queue = deque()
        for q in range(n):
            if p.violations[q]:
                alive[q] = False
                self.reason[q] = ("violation", p.violations[q][0])
                queue.append(q)
        while True:
            # uncontrollable closure: a state that can be pushed out is out
            while queue:
                d = queue.popleft()
                for q, ev in pred[d]:
                    if alive[q] and ev not in self.ctrl:
                        alive[q] = False
                        self.reason[q] = ("uncontrollable", ev, d)
                        queue.append(q)
            # nonblocking: states that cannot reach a marked state among the living
            co = [False] * n
            back = deque(q for q in range(n) if alive[q] and p.marked[q])
            for q in back:
                co[q] = True
            while back:
                d = back.popleft()
                for q, _ in pred[d]:
                    if alive[q] and not co[q]:
                        co[q] = True
                        back.append(q)
            newly = [q for q in range(n) if alive[q] and not co[q]]
            if not newly:
                break
            for q in newly:
                alive[q] = False
                self.reason[q] = ("blocking",)
                queue.append(q)
        return {q for q in range(n) if alive[q]} if n and alive[0] else set()

    # ------------------------------------------------------- supervisor map
    def _map_supervisor(self) -> list[int]:
        """Product state of every supervisor state (and a BFS tree for the prefixes)."""
        if self._sup_map is not None:
            return self._sup_map
        S = self.supervisor
        if S is None:
            raise ValueError("no supervisor given to explain")
        ss = self._succ_dicts(S)
        m = [-1] * S.n_states
        parent: list[tuple[int, int] | None] = [None] * S.n_states
        if S.n_states and self.p.pairs:
            m[S.initial] = 0
            queue = deque([S.initial])
            while queue:
                x = queue.popleft()
                for ev in sorted(ss[x]):
                    y = ss[x][ev]
                    q = self.p.succ[m[x]].get(ev)
                    if q is None:
                        raise ValueError(f"the supervisor's event {ev} in state {x} is not in "
                                         f"L(G) ∩ L(E): not a supervisor of this plant/spec")
                    if m[y] < 0:
                        m[y] = q
                        parent[y] = (x, ev)
                        queue.append(y)
        self._sup_map = m
        self._sup_succ = ss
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
        g = self.p.pairs[m[state]][0]
        return [ev for ev in sorted(self._gs[g])
                if ev in self.ctrl and ev not in self._sup_succ[state]]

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
        g = self.p.pairs[q][0]
        if event not in self._gs[g]:
            raise ValueError(f"the plant cannot do event {event} in supervisor state {state} "
                             f"({self._plant_name(q)}): nothing to disable")
        if event in self._sup_succ[state]:
            raise ValueError(f"event {event} is enabled in supervisor state {state}")
        prefix = self._prefix(state)
        steps = tuple(self.step(e) for e in prefix)
        nxt = self.p.succ[q].get(event)
        if nxt is None:
            return Explanation("spec", state, self.step(event), steps,
                               specs=self._blame(prefix, event),
                               end_state=self._plant_name(q))
        if nxt in self.good:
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
        if self.good:
            return None
        if not self.p.pairs:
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
        path = _blocking(len(self.p.pairs), 0, self.p.succ, self.p.marked)
        return None if path is None else [self.step(e) for e in path]

    # ------------------------------------------------------------ internals
    def _witness(self, start: int):
        """Shortest uncontrollable string from an excluded state to its cause."""
        parent: dict[int, tuple[int, int] | None] = {start: None}
        queue = deque([start])
        found = None
        while queue:
            q = queue.popleft()
            r = self.reason.get(q)
            if r is not None and r[0] in ("violation", "blocking"):
                found = q
                break
            for ev, d in sorted(self.p.succ[q].items()):
                if ev not in self.ctrl and d not in self.good and d not in parent:
                    parent[d] = (q, ev)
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
        r = self.reason[found]
        if r[0] == "violation":
            return "violation", string + [r[1]], found
        return "blocking", string, found

    def _absolute(self, q: int, kind: str) -> bool:
        if kind != "blocking":
            return False
        seen = {q}
        queue = deque([q])
        while queue:
            x = queue.popleft()
            if self.p.marked[x]:
                return False
            for d in self.p.succ[x].values():
                if d not in seen:
                    seen.add(d)
                    queue.append(d)
        return True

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
