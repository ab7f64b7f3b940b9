"""SUPCON: the supremal controllable, nonblocking sublanguage of L_m(G) ∩ L_m(E).

Works directly on the product G × E (MEET semantics, as TCT: an event of the
plant that the specification does not know is disabled by it). The product is
built breadth-first over mixed-radix codes; a product state where the plant
allows an uncontrollable event that the specification forbids is bad at once
and is not expanded (as libFAUDES and TCT do). Then a fixpoint over boolean
arrays alternates two backward searches on the reversed transition graph:

1. controllability: every state with an uncontrollable path into a bad state
   is bad;
2. nonblocking: every good state that cannot reach a marked good state through
   good states is bad;

until nothing changes. The result is the good part reachable from the initial
state, numbered in TCT order (BFS, events of a state by increasing code); it is
empty (0 states) when the initial state is bad.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from des._engine import bfs_mask, explore
from des.automaton import Automaton
from des.product import automaton_from_exploration, global_tables, merged_event_names
from des.reach import reverse_csr

__all__ = ["supcon"]


def supcon(plant: Automaton, spec: Automaton, *, with_states: bool = False,
           name: str | None = None, progress: Callable[[str], None] | None = None,
           numbering: str = "bfs"):
    """TCT SUPCON(plant, spec).

    Controllability of events is the plant's (`plant.controllable`); a shared
    event classified differently by the specification is an error. The result's
    alphabet and controllable events are the plant's. With ``with_states=True``
    returns ``(supervisor, plant_states)``: the plant state behind each
    supervisor state (int64 array).

    ``numbering="bfs"`` (default) numbers the supervisor in BFS order of its own
    graph (events by increasing code). ``numbering="tct"`` reproduces TCT's own
    numbering exactly: the order of the states in the full product MEET(G, E),
    with the removed states squeezed out; it needs the whole product, bad states
    expanded too, so it is slower and uses more memory.
    """
    if numbering not in ("bfs", "tct"):
        raise ValueError(f"supcon: unknown numbering {numbering!r} (use 'bfs' or 'tct')")
    for which, a in (("plant", plant), ("spec", spec)):
        if not isinstance(a, Automaton):
            raise TypeError(f"supcon: {which} must be an Automaton, got {type(a).__name__}")
    ctrl_plant = set(plant.controllable)
    ctrl_spec = set(spec.controllable)
    for e in sorted(set(plant.alphabet) & set(spec.alphabet)):
        if (e in ctrl_plant) != (e in ctrl_spec):
            raise ValueError(
                f"supcon: event {e} is {'controllable' if e in ctrl_plant else 'uncontrollable'}"
                f" in the plant {plant.name} but not in the specification {spec.name}")
    name = name or f"SUPCON({plant.name},{spec.name})"
    kwargs = dict(alphabet=plant.alphabet, controllable=plant.controllable, name=name,
                  event_names=merged_event_names([plant, spec]))

    def empty():
        out = Automaton(0, [], [], 0, **kwargs)
        return (out, np.zeros(0, dtype=np.int64)) if with_states else out

    if plant.n_states == 0 or spec.n_states == 0:
        return empty()
    say = progress or (lambda msg: None)

    events = sorted(set(plant.alphabet) & set(spec.alphabet))
    t_plant, t_spec = global_tables([plant, spec], events)
    # uncontrollable plant events, with the spec's column (-1 everywhere if unknown)
    unc = [e for e in plant.alphabet if e not in ctrl_plant]
    unc_plant = plant.table[:, [plant.event_index[e] for e in unc]] if unc else None
    unc_spec = np.full((spec.n_states, len(unc)), -1, dtype=np.int64)
    for j, e in enumerate(unc):
        if e in spec.event_index:
            unc_spec[:, j] = spec.table[:, spec.event_index[e]]

    def prune(states):
        g, s = states
        bad = np.zeros(g.size, dtype=bool)
        for j in range(len(unc)):
            bad |= (unc_plant[g, j] >= 0) & (unc_spec[s, j] < 0)
        return bad

    def explored(count, frontier):
        say(f"product: {count} states, frontier {frontier}")

    ex = explore([plant.n_states, spec.n_states], [t_plant, t_spec],
                 [[0, 1]] * len(events), [plant.initial, spec.initial],
                 prune=prune if unc and numbering == "bfs" else None, progress=explored)
    if numbering == "tct" and unc:
        # the full product was explored; mark the immediately bad states now
        bad0 = np.zeros(ex.n_states, dtype=bool)
        for lo in range(0, ex.n_states, 1 << 20):
            part = ex.codes[lo:lo + (1 << 20)]
            bad0[lo:lo + part.size] = prune([ex.component_states(0, part),
                                             ex.component_states(1, part)])
        ex.pruned = bad0
    n = ex.n_states
    g_of = ex.component_states(0)
    s_of = ex.component_states(1)
    marked = plant.marked_mask[g_of] & spec.marked_mask[s_of]
    del s_of
    say(f"product done: {n} states, {ex.dst.size} transitions; fixpoint")

    good = ~ex.pruned
    ucol = np.array([e not in ctrl_plant for e in events], dtype=bool)
    rptr, rsrc, rcol = reverse_csr(n, ex.indptr, ex.dst, ex.cols)
    # the uncontrollable edges only, still grouped by target
    uedge = ucol[rcol] if rcol.size else np.zeros(0, dtype=bool)
    del rcol
    rdst = np.repeat(np.arange(n, dtype=np.int32), np.diff(rptr))
    ucount = np.bincount(rdst[uedge], minlength=n)
    del rdst
    uptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(ucount, out=uptr[1:])
    usrc = rsrc[uedge]
    del uedge, ucount

    newly_bad = np.flatnonzero(ex.pruned)
    rounds = 0
    while True:
        rounds += 1
        if newly_bad.size:
            bad = bfs_mask(uptr, usrc, newly_bad, allowed=good, keep_sources=True)
            good &= ~bad
        if not good[0]:
            break
        co = bfs_mask(rptr, rsrc, np.flatnonzero(marked & good), allowed=good)
        blocking = good & ~co
        say(f"fixpoint round {rounds}: {int(good.sum())} good, "
            f"{int(blocking.sum())} blocking")
        if not blocking.any():
            break
        good &= ~blocking
        newly_bad = np.flatnonzero(blocking)
    del rptr, rsrc, uptr, usrc
    if not good[0]:
        return empty()
    sup, order = automaton_from_exploration(
        ex, events, marked, keep=good, numbering="bfs" if numbering == "bfs" else "index",
        **kwargs)
    say(f"supervisor: {sup.n_states} states, {sup.n_transitions} transitions")
    if with_states:
        return sup, g_of[order].astype(np.int64)
    return sup
