"""MINSTATE: the minimal-state automaton with the same closed and marked language."""
from __future__ import annotations

import numpy as np

from des.automaton import Automaton
from des.reach import reachable, subautomaton

__all__ = ["minstate", "equivalence_classes"]


def equivalence_classes(a: Automaton) -> np.ndarray:
    """Class id of each state under language equivalence (Moore refinement).

    Two states are equivalent when they agree on marking, on which events are
    defined, and their successors are equivalent; classes refine the marking
    partition until stable, each round vectorised over states and events.
    """
    n = a.n_states
    tab = a.table
    cls = a.marked_mask.astype(np.int64)
    n_cls = int(np.unique(cls).size)
    while True:
        key = cls.copy()
        for k in range(tab.shape[1]):
            succ = tab[:, k]
            sc = np.where(succ >= 0, cls[np.maximum(succ, 0)], -1) + 1
            _, key = np.unique(key * (n + 1) + sc, return_inverse=True)
        new_n = int(key.max()) + 1 if n else 0
        cls = key.astype(np.int64)
        if new_n == n_cls:
            return cls
        n_cls = new_n


def minstate(a: Automaton, *, name: str | None = None) -> Automaton:
    """TCT MINSTATE on the reachable part, numbered in TCT order."""
    name = name or a.name
    if a.n_states == 0:
        return subautomaton(a, np.zeros(0, dtype=bool), name=name)
    r = subautomaton(a, reachable(a), name=name)
    cls = equivalence_classes(r)
    n_cls = int(cls.max()) + 1
    rep = np.full(n_cls, r.n_states, dtype=np.int64)
    np.minimum.at(rep, cls, np.arange(r.n_states))
    is_rep = np.zeros(r.n_states, dtype=bool)
    is_rep[rep] = True
    rows = r.transitions[is_rep[r.transitions[:, 0]]]
    trans = np.stack((cls[rows[:, 0]], rows[:, 1], cls[rows[:, 2]]), axis=1)
    q = Automaton(n_cls, trans, np.unique(cls[r.marked]), int(cls[r.initial]),
                  alphabet=r.alphabet, controllable=r.controllable, name=name,
                  event_names=r.event_names)
    return subautomaton(q, np.ones(n_cls, dtype=bool), name=name)
