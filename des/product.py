"""SYNC (synchronous product) and MEET (product), as TCT defines them.

SYNC: an event shared by several components occurs only when all of them take
it; an event of one component's alphabet only moves that component. The result
alphabet is the union. MEET: every event synchronises, so L(meet) = L1 ∩ L2 and
L_m(meet) = L_m1 ∩ L_m2; the result alphabet is the intersection of the
alphabets (the only events that can occur; TCT keeps no separate alphabet, so
this matches TCT whenever these events occur on the result's transitions).
A product state is marked when all its components are. Results are the
reachable part, numbered in TCT order (BFS, events by increasing code).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from des._engine import Exploration, explore
from des.automaton import Automaton

__all__ = ["sync", "meet", "merged_controllable", "merged_event_names"]


def merged_controllable(automata: Sequence[Automaton], events) -> tuple[int, ...]:
    """Controllable events among `events`; raises if components disagree."""
    status: dict[int, tuple[bool, str]] = {}
    for a in automata:
        ctrl = set(a.controllable)
        for e in a.alphabet:
            c = e in ctrl
            if e in status and status[e][0] != c:
                other = status[e][1]
                raise ValueError(
                    f"event {e} is {'controllable' if c else 'uncontrollable'} in {a.name} "
                    f"but {'controllable' if status[e][0] else 'uncontrollable'} in {other}")
            status.setdefault(e, (c, a.name))
    return tuple(sorted(e for e in events if status.get(e, (e % 2 == 1,))[0]))


def merged_event_names(automata: Sequence[Automaton]) -> dict[int, str]:
    names: dict[int, str] = {}
    for a in automata:
        for k, v in a.event_names.items():
            names.setdefault(k, v)
    return names


def global_tables(automata: Sequence[Automaton], events: Sequence[int]) -> list[np.ndarray]:
    """Each component's successor table over the global event list (-1 if undefined)."""
    events = [int(e) for e in events]
    out = []
    for a in automata:
        if tuple(events) == a.alphabet:
            out.append(a.table)               # no copy: same columns
            continue
        ks = [k for k, e in enumerate(events) if e in a.event_index]
        js = [a.event_index[events[k]] for k in ks]
        tab = np.full((a.n_states, len(events)), -1, dtype=a.table.dtype)
        if ks:
            tab[:, ks] = a.table[:, js]
        out.append(tab)
    return out


def automaton_from_exploration(ex: Exploration, events: Sequence[int],
                               marked_mask: np.ndarray, keep: np.ndarray | None = None,
                               numbering: str = "bfs",
                               **kwargs) -> tuple[Automaton, np.ndarray]:
    """Build the result automaton of an exploration (optionally only states in `keep`).

    Returns the automaton and the exploration index of each of its states. With
    `keep`, the kept states reachable from state 0 are renumbered: in BFS order
    of the kept subgraph (``numbering="bfs"``), or in their exploration order
    (``numbering="index"``: the order of the product they were cut from).
    """
    from des._engine import bfs_mask, bfs_order, gather_edges
    events = np.asarray(events, dtype=np.int64)
    if keep is None:
        order = np.arange(ex.n_states, dtype=np.int64)
        pos = np.arange(ex.dst.size, dtype=np.int64)
        lens = np.diff(ex.indptr)
        src = np.repeat(np.arange(ex.n_states, dtype=np.int64), lens)
        dst = ex.dst.astype(np.int64)
        cols = ex.cols
    else:
        if not ex.n_states or not keep[0]:
            order = np.zeros(0, dtype=np.int64)
        elif numbering == "bfs":
            order = bfs_order(ex.indptr, ex.dst, 0, allowed=keep)
        elif numbering == "index":
            order = np.flatnonzero(bfs_mask(ex.indptr, ex.dst, [0], allowed=keep))
        else:
            raise ValueError(f"unknown numbering {numbering!r} (use 'bfs' or 'index')")
        number = np.full(ex.n_states, -1, dtype=np.int64)
        number[order] = np.arange(order.size)
        pos = gather_edges(ex.indptr, order)
        lens = ex.indptr[order + 1] - ex.indptr[order]
        src = np.repeat(np.arange(order.size, dtype=np.int64), lens)
        dst = number[ex.dst[pos]]
        cols = ex.cols[pos]
        ok = dst >= 0
        src, dst, cols = src[ok], dst[ok], cols[ok]
    trans = np.empty((src.size, 3), dtype=np.int64)
    trans[:, 0] = src
    trans[:, 1] = events[cols] if events.size else 0
    trans[:, 2] = dst
    marked = np.flatnonzero(marked_mask[order])
    aut = Automaton(order.size, trans, marked, 0, _trusted=True, **kwargs)
    return aut, order


def _product(automata: Sequence[Automaton], mode: str, name: str | None,
             progress=None) -> tuple[Automaton, np.ndarray]:
    if not automata:
        raise ValueError(f"{mode} needs at least one automaton")
    for a in automata:
        if not isinstance(a, Automaton):
            raise TypeError(f"{mode}: expected Automaton, got {type(a).__name__}")
    alphabets = [set(a.alphabet) for a in automata]
    alphabet = sorted(set.union(*alphabets) if mode == "sync" else set.intersection(*alphabets))
    ctrl = merged_controllable(automata, alphabet)
    names = merged_event_names(automata)
    names = {k: v for k, v in names.items() if k in set(alphabet)} if mode == "meet" else names
    name = name or (f"{mode.upper()}(" + ",".join(a.name for a in automata) + ")")
    if any(a.n_states == 0 for a in automata):
        return (Automaton(0, [], [], 0, alphabet=alphabet, controllable=ctrl, name=name,
                          event_names=names),
                np.zeros((0, len(automata)), dtype=np.int64))
    tables = global_tables(automata, alphabet)
    if mode == "sync":
        participants = [[c for c, al in enumerate(alphabets) if e in al] for e in alphabet]
    else:
        participants = [list(range(len(automata))) for _ in alphabet]
    report = None
    if progress is not None:
        def report(count, frontier):
            progress(f"{mode}: {count} states, frontier {frontier}")
    ex = explore([a.n_states for a in automata], tables, participants,
                 [a.initial for a in automata], progress=report)
    states = np.stack([ex.component_states(c) for c in range(len(automata))], axis=1)
    marked = np.ones(ex.n_states, dtype=bool)
    for c, a in enumerate(automata):
        marked &= a.marked_mask[states[:, c]]
    aut, _ = automaton_from_exploration(ex, alphabet, marked, alphabet=alphabet,
                                        controllable=ctrl, name=name, event_names=names)
    return aut, states


def _fold(automata, mode, name, with_states, progress):
    try:
        aut, states = _product(automata, mode, name, progress)
    except OverflowError:
        # too many components for one 62-bit code: fold in two halves
        half = len(automata) // 2
        left, ls = _fold(automata[:half], mode, None, True, progress)
        right, rs = _fold(automata[half:], mode, None, True, progress)
        aut, pair = _product([left, right], mode, name, progress)
        states = np.concatenate((ls[pair[:, 0]], rs[pair[:, 1]]), axis=1)
    return (aut, states) if with_states else aut


def sync(*automata: Automaton, with_states: bool = False, name: str | None = None,
         progress=None):
    """TCT SYNC: synchronous product (shared events synchronise, alphabet = union).

    `progress`, if given, is called with a short message after each BFS level. With ``with_states=True`` returns ``(automaton, states)`` where ``states`` is an
    ``(n_states, len(automata))`` int array: the component states of each state.
    """
    return _fold(list(automata), "sync", name, with_states, progress)


def meet(*automata: Automaton, with_states: bool = False, name: str | None = None,
         progress=None):
    """TCT MEET: product where all events synchronise (L = ∩ L_i, L_m = ∩ L_m,i).

    The result alphabet is the intersection of the alphabets. ``with_states`` as
    for `sync`.
    """
    return _fold(list(automata), "meet", name, with_states, progress)
