"""SELFLOOP: make events always possible (and irrelevant) in an automaton."""
from __future__ import annotations

from typing import Iterable

import numpy as np

from des.automaton import Automaton

__all__ = ["selfloop"]


def selfloop(a: Automaton, events: Iterable[int], *, name: str | None = None) -> Automaton:
    """TCT SELFLOOP: add a self-loop on every event of `events` at every state.

    The events join the alphabet (new ones controllable iff odd). A state that
    already has one of the events to another state is an error (the result
    would be nondeterministic); an existing self-loop is kept.
    """
    events = sorted({int(e) for e in events})
    if events and events[0] < 0:
        raise ValueError(f"selfloop: event codes must be >= 0, got {events[0]}")
    n = a.n_states
    rows = [a.transitions]
    for e in events:
        succ = a.successors(e)
        clash = np.flatnonzero((succ >= 0) & (succ != np.arange(n)))
        if clash.size:
            s = int(clash[0])
            raise ValueError(f"selfloop: state {s} of {a.name} already has event {e} "
                             f"to state {int(succ[s])}")
        missing = np.flatnonzero(succ < 0)
        rows.append(np.stack((missing, np.full(missing.size, e), missing), axis=1))
    alphabet = sorted(set(a.alphabet) | set(events))
    ctrl = set(a.controllable) | {e for e in events if e not in a.alphabet and e % 2 == 1}
    return Automaton(n, np.concatenate(rows).astype(np.int64), a.marked, a.initial,
                     alphabet=alphabet, controllable=sorted(ctrl), name=name or a.name,
                     event_names=a.event_names, state_names=a.state_names)
