"""Reachability, coreachability, TRIM and TCT renumbering of sub-automata."""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from des._engine import bfs_mask, bfs_order, gather_edges
from des.automaton import Automaton

__all__ = ["reachable", "coreachable", "trim", "subautomaton", "is_nonblocking",
           "is_trim", "reverse_csr"]


def reverse_csr(n: int, indptr: np.ndarray, dst: np.ndarray, data: np.ndarray | None = None):
    """Transpose a CSR graph: returns (rindptr, rsrc[, rdata]) grouping edges by target."""
    if data is None:
        payload = np.ones(dst.size, dtype=np.int8)
    else:
        payload = data
    m = sp.csr_matrix((payload, dst.astype(np.int32, copy=False),
                       indptr.astype(np.int64, copy=False)), shape=(n, n))
    t = m.tocsc()
    if data is None:
        return t.indptr, t.indices
    return t.indptr, t.indices, t.data


def reachable(a: Automaton) -> np.ndarray:
    """Sorted ids of the states reachable from the initial state."""
    if a.n_states == 0:
        return np.zeros(0, dtype=np.int64)
    return np.flatnonzero(bfs_mask(a.indptr, a.transitions[:, 2], [a.initial]))


def coreachable(a: Automaton) -> np.ndarray:
    """Sorted ids of the states from which a marked state can be reached."""
    if a.n_states == 0:
        return np.zeros(0, dtype=np.int64)
    rptr, rsrc = reverse_csr(a.n_states, a.indptr, a.transitions[:, 2])
    return np.flatnonzero(bfs_mask(rptr, rsrc, a.marked))


def subautomaton(a: Automaton, keep, *, name: str | None = None, with_states: bool = False,
                 numbering: str = "bfs"):
    """The part of `a` on the states in `keep` (bool mask or ids) reachable from the
    initial state through kept states. Empty automaton if the initial state is
    not kept.

    ``numbering="bfs"``: renumbered in BFS order of discovery, events of a state
    by increasing code (the initial state becomes 0). ``numbering="tct"``: the
    kept states keep their relative order (TCT's compaction, as its TRIM does).
    With ``with_states=True`` also returns the original id of each new state.
    """
    if numbering not in ("bfs", "tct"):
        raise ValueError(f"unknown numbering {numbering!r} (use 'bfs' or 'tct')")
    keep = np.asarray(keep)
    if keep.dtype != bool:
        mask = np.zeros(a.n_states, dtype=bool)
        mask[keep.astype(np.int64)] = True
        keep = mask
    name = name or a.name
    if a.n_states == 0 or not keep[a.initial]:
        out = Automaton(0, [], [], 0, alphabet=a.alphabet, controllable=a.controllable,
                        name=name, event_names=a.event_names)
        return (out, np.zeros(0, dtype=np.int64)) if with_states else out
    if numbering == "bfs":
        order = bfs_order(a.indptr, a.transitions[:, 2], a.initial, allowed=keep)
    else:
        order = np.flatnonzero(bfs_mask(a.indptr, a.transitions[:, 2], [a.initial],
                                        allowed=keep))
    number = np.full(a.n_states, -1, dtype=np.int64)
    number[order] = np.arange(order.size)
    pos = gather_edges(a.indptr, order)
    lens = a.indptr[order + 1] - a.indptr[order]
    src = np.repeat(np.arange(order.size, dtype=np.int64), lens)
    rows = a.transitions[pos]
    dst = number[rows[:, 2]]
    ok = dst >= 0
    trans = np.stack((src[ok], rows[ok, 1], dst[ok]), axis=1)
    marked = np.flatnonzero(a.marked_mask[order])
    names = [a.state_names[i] for i in order] if a.state_names is not None else None
    out = Automaton(order.size, trans, marked, int(number[a.initial]), alphabet=a.alphabet,
                    controllable=a.controllable, name=name, event_names=a.event_names,
                    state_names=names, _trusted=True)
    return (out, order) if with_states else out


def trim(a: Automaton, *, name: str | None = None, numbering: str = "bfs") -> Automaton:
    """TCT TRIM: the reachable and coreachable part.

    Numbered in BFS order by default; ``numbering="tct"`` keeps the states'
    relative order, exactly as TCT's TRIM numbers them.
    """
    if a.n_states == 0:
        return subautomaton(a, np.zeros(0, dtype=bool), name=name, numbering=numbering)
    return subautomaton(a, coreachable(a), name=name, numbering=numbering)


def is_nonblocking(a: Automaton) -> bool:
    """Every reachable state can reach a marked state (the empty automaton counts)."""
    if a.n_states == 0:
        return True
    reach = reachable(a)
    co = np.zeros(a.n_states, dtype=bool)
    co[coreachable(a)] = True
    return bool(co[reach].all())


def is_trim(a: Automaton) -> bool:
    """Every state is reachable and coreachable."""
    return a.n_states == 0 or (reachable(a).size == a.n_states
                               and coreachable(a).size == a.n_states)
