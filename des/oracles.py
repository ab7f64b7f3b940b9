"""des automata as inputs of the reference tool libFAUDES (the `faudes` PyPI package).

One builder for the benchmark (bench/synthesis.py) and the differential tests, so that
every comparison hands libFAUDES the same generator. libFAUDES is optional: it is
imported when a generator is built, never when des is imported.
"""
from __future__ import annotations

from typing import Iterable

from des.automaton import Automaton


def to_faudes(a: Automaton, *, system: bool = True, alphabet: Iterable[int] = ()):
    """`a` as a libFAUDES generator: state s is faudes state s + 1, event e is "e<e>".

    system=True gives a `faudes.System` whose controllable events are `a.controllable`
    (an event of `alphabet` that `a` does not use is controllable when odd, des's
    default); system=False a plain `faudes.Generator` (a specification, say).
    `alphabet` adds events with no transition (SUPCON and controllability need plant
    and specification over one alphabet).
    """
    try:
        import faudes
    except ImportError as exc:
        raise ImportError("libFAUDES is not installed (pip install faudes)") from exc
    g = faudes.System() if system else faudes.Generator()
    own = set(a.alphabet)
    idx = {}
    for e in sorted(own | {int(x) for x in alphabet}):
        if not system:
            idx[e] = g.InsEvent(f"e{e}")
        elif (e in a.controllable) if e in own else e % 2 == 1:
            idx[e] = g.InsControllableEvent(f"e{e}")
        else:
            idx[e] = g.InsUncontrollableEvent(f"e{e}")
    for s in range(a.n_states):
        g.InsState(s + 1)
    if a.n_states:  # the empty automaton has no initial state
        g.SetInitState(a.initial + 1)
    for s in a.marked.tolist():
        g.SetMarkedState(s + 1)
    st = g.SetTransition
    for s, e, d in a.transitions.tolist():
        st(s + 1, idx[e], d + 1)
    return g
