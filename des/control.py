"""Checks of a supervisor against a plant: controllability, control data, conflict.

All of them work on the product (MEET) of plant and supervisor, as TCT does:
an event the supervisor does not allow at its current state is disabled.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from des._engine import discovery_trace, explore, sorted_unique
from des.automaton import Automaton
from des.product import global_tables, meet
from des.reach import is_nonblocking

__all__ = ["ControllabilityResult", "is_controllable", "condat", "nonconflict"]


@dataclass(frozen=True)
class ControllabilityResult:
    """Outcome of `is_controllable`; truthy when the supervisor is controllable.

    When it is not: `sup_state` and `plant_state` are the reachable state pair
    where the plant allows the uncontrollable `event` and the supervisor does
    not, and `trace` is a shortest event string leading to that pair.
    """
    controllable: bool
    sup_state: int | None = None
    plant_state: int | None = None
    event: int | None = None
    trace: tuple[int, ...] = field(default_factory=tuple)

    def __bool__(self) -> bool:
        return self.controllable

    def __str__(self) -> str:
        if self.controllable:
            return "controllable"
        return (f"not controllable: after {list(self.trace)} the plant (state "
                f"{self.plant_state}) allows uncontrollable event {self.event} but the "
                f"supervisor (state {self.sup_state}) does not")


def _pair_product(plant: Automaton, sup: Automaton, prune=None):
    events = sorted(set(plant.alphabet) & set(sup.alphabet))
    t_sup, t_plant = global_tables([sup, plant], events)
    ex = explore([sup.n_states, plant.n_states], [t_sup, t_plant], [[0, 1]] * len(events),
                 [sup.initial, plant.initial], prune=prune)
    return ex, events


def _columns(a: Automaton, events) -> np.ndarray:
    """a's successor table restricted to `events` (-1 for events a does not know)."""
    out = np.full((a.n_states, len(events)), -1, dtype=a.table.dtype)
    ks = [k for k, e in enumerate(events) if e in a.event_index]
    if ks:
        out[:, ks] = a.table[:, [a.event_index[events[k]] for k in ks]]
    return out


def is_controllable(plant: Automaton, sup: Automaton) -> ControllabilityResult:
    """Is L(sup) ∩ L(plant) controllable w.r.t. the plant's uncontrollable events?"""
    if plant.n_states == 0 or sup.n_states == 0:
        return ControllabilityResult(True)
    unc = list(plant.uncontrollable)
    if not unc:
        return ControllabilityResult(True)
    u_plant = _columns(plant, unc)
    u_sup = _columns(sup, unc)

    def offending(states):
        s, g = states
        bad = np.zeros(s.size, dtype=bool)
        for j in range(len(unc)):
            bad |= (u_plant[g, j] >= 0) & (u_sup[s, j] < 0)
        return bad

    ex, events = _pair_product(plant, sup, prune=offending)
    hits = np.flatnonzero(ex.pruned)
    if hits.size == 0:
        return ControllabilityResult(True)
    first = int(hits[0])  # BFS order: a shortest string
    s = int(ex.component_states(0, ex.codes[first:first + 1])[0])
    g = int(ex.component_states(1, ex.codes[first:first + 1])[0])
    event = next(e for j, e in enumerate(unc) if u_plant[g, j] >= 0 and u_sup[s, j] < 0)
    trace = tuple(events[c] for c in discovery_trace(ex, first))
    return ControllabilityResult(False, s, g, int(event), trace)


def condat(plant: Automaton, sup: Automaton) -> dict[int, tuple[int, ...]]:
    """TCT CONDAT: for each supervisor state, the controllable plant events it disables.

    An event is disabled at supervisor state x when, at some reachable pair
    (x, plant state g), the plant allows it and the supervisor does not. Every
    supervisor state is a key (possibly with an empty tuple). Uncontrollable
    events are not listed; `is_controllable` reports those.
    """
    out = {x: () for x in range(sup.n_states)}
    ctrl = list(plant.controllable)
    if plant.n_states == 0 or sup.n_states == 0 or not ctrl:
        return out
    c_plant = _columns(plant, ctrl)
    c_sup = _columns(sup, ctrl)
    ex, _ = _pair_product(plant, sup)
    s = ex.component_states(0)
    g = ex.component_states(1)
    keys = []
    for j in range(len(ctrl)):
        hit = np.flatnonzero((c_plant[g, j] >= 0) & (c_sup[s, j] < 0))
        keys.append(s[hit] * len(ctrl) + j)
    keys = sorted_unique(np.concatenate(keys))      # sorted by (state, event)
    if keys.size == 0:
        return out
    states, cols = np.divmod(keys, len(ctrl))
    events = np.asarray(ctrl, dtype=np.int64)[cols].tolist()
    cuts = np.flatnonzero(np.diff(states)) + 1
    starts = [0] + cuts.tolist()
    ends = cuts.tolist() + [keys.size]
    for x, lo, hi in zip(states[starts].tolist(), starts, ends):
        out[x] = tuple(events[lo:hi])
    return out


def nonconflict(a: Automaton, b: Automaton) -> bool:
    """TCT NONCONFLICT: every reachable state of MEET(a, b) is coreachable."""
    return is_nonblocking(meet(a, b))
