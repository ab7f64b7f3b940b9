"""ISOMORPH: equality of automata up to state numbering."""
from __future__ import annotations

import numpy as np

from des.automaton import Automaton
from des.reach import subautomaton

__all__ = ["isomorph", "canonical"]


def canonical(a: Automaton) -> Automaton:
    """The reachable part of `a` renumbered in TCT order (BFS, events increasing).

    Deterministic automata with one initial state are isomorphic on their
    reachable parts exactly when their canonical forms have equal transitions
    and marking.
    """
    if a.n_states == 0:
        return a
    return subautomaton(a, np.ones(a.n_states, dtype=bool))


def isomorph(a: Automaton, b: Automaton) -> bool:
    """TCT ISOMORPH on reachable parts: same structure up to renaming states.

    Alphabets are not compared (TCT has none beyond the transitions).
    """
    ca, cb = canonical(a), canonical(b)
    return (ca.n_states == cb.n_states
            and np.array_equal(ca.marked, cb.marked)
            and np.array_equal(ca.transitions, cb.transitions))
