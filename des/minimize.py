"""MINSTATE: the minimal-state automaton with the same closed and marked language."""
from __future__ import annotations

import numpy as np

from des._engine import sorted_unique
from des.automaton import Automaton
from des.reach import reachable, subautomaton

__all__ = ["minstate", "equivalence_classes"]


# Moore rounds before switching to Hopcroft (deep automata, e.g. long chains,
# need as many Moore rounds as their longest shortest distinguishing string).
# A vectorised Moore round costs about n*k array cells, the Python Hopcroft
# about n*k*log2(n) interpreted steps: Moore wins for some 50*log2(n) rounds.
MOORE_ROUNDS_PER_LOG2 = 50


def equivalence_classes(a: Automaton, method: str = "auto") -> np.ndarray:
    """Class id of each state under language equivalence.

    Two states are equivalent when they agree on marking, on which events are
    defined, and their successors are equivalent. ``method="moore"`` refines the
    marking partition in rounds vectorised over states and events;
    ``"hopcroft"`` runs Hopcroft's algorithm (smaller-half splitting);
    ``"auto"`` does Moore rounds and finishes with Hopcroft if they have not
    converged after ``MOORE_ROUNDS_PER_LOG2 * log2(n)`` rounds.
    """
    if method not in ("auto", "moore", "hopcroft"):
        raise ValueError(f"unknown method {method!r} (use 'auto', 'moore' or 'hopcroft')")
    n = a.n_states
    tab = a.table
    cls = a.marked_mask.astype(np.int64)
    if n == 0:
        return cls
    n_cls = int(sorted_unique(cls).size)
    rounds = 0
    limit = int(MOORE_ROUNDS_PER_LOG2 * np.log2(n + 2))
    while method != "hopcroft":
        if method == "auto" and rounds >= limit:
            break
        rounds += 1
        # signature of a state: its class and the classes of its successors
        sig = np.empty((n, tab.shape[1] + 1), dtype=np.int32 if n < 1 << 31 else np.int64)
        sig[:, 0] = cls
        sig[:, 1:] = np.where(tab >= 0, cls[np.maximum(tab, 0)], -1)
        order = np.lexsort(sig.T[::-1])
        ordered = sig[order]
        step = np.any(ordered[1:] != ordered[:-1], axis=1)
        key = np.empty(n, dtype=np.int64)
        key[order] = np.concatenate(([0], np.cumsum(step)))
        new_n = int(key[order[-1]]) + 1
        cls = key
        if new_n == n_cls:
            return cls
        n_cls = new_n
    return _hopcroft(tab, cls)


def _hopcroft(tab: np.ndarray, cls: np.ndarray) -> np.ndarray:
    """Hopcroft refinement of the partition `cls` (any partition coarser than the
    result) of the automaton completed with a sink for undefined transitions."""
    n, n_ev = tab.shape
    sink = n
    succ = np.where(tab >= 0, tab, sink)
    preds = []
    for k in range(n_ev):
        col = np.concatenate((succ[:, k], [sink]))
        order = np.argsort(col, kind="stable")
        ptr = np.searchsorted(col[order], np.arange(n + 2))
        preds.append((ptr.tolist(), order.tolist()))
    _, first = np.unique(cls, return_inverse=True)
    block_of = first.tolist() + [int(first.max()) + 1]
    blocks: list[set[int]] = [set() for _ in range(block_of[-1] + 1)]
    for state, b in enumerate(block_of):
        blocks[b].add(state)
    work = {(b, k) for b in range(len(blocks)) for k in range(n_ev)}
    while work:
        b, k = work.pop()
        ptr, order = preds[k]
        touched: dict[int, set[int]] = {}
        for y in blocks[b]:
            for p in order[ptr[y]:ptr[y + 1]]:
                touched.setdefault(block_of[p], set()).add(p)
        for c, part in touched.items():
            if len(part) == len(blocks[c]):
                continue
            new = len(blocks)
            blocks[c] -= part
            blocks.append(part)
            for p in part:
                block_of[p] = new
            for j in range(n_ev):
                if (c, j) in work:
                    work.add((new, j))
                else:
                    work.add((new, j) if len(part) <= len(blocks[c]) else (c, j))
    _, out = np.unique(np.asarray(block_of[:n]), return_inverse=True)
    return out.astype(np.int64)


def minstate(a: Automaton, *, name: str | None = None, numbering: str = "bfs") -> Automaton:
    """TCT MINSTATE: the minimal automaton of the reachable part (same closed and
    marked language).

    Numbered in BFS order by default; ``numbering="tct"`` orders the classes by
    their smallest original state, exactly as TCT's MINSTATE numbers them.
    """
    if numbering not in ("bfs", "tct"):
        raise ValueError(f"unknown numbering {numbering!r} (use 'bfs' or 'tct')")
    name = name or a.name
    if a.n_states == 0:
        return subautomaton(a, np.zeros(0, dtype=bool), name=name)
    r = subautomaton(a, reachable(a), name=name, numbering="tct")
    cls = equivalence_classes(r)
    # label classes by their smallest member (r keeps a's relative order)
    _, first, cls = np.unique(cls, return_index=True, return_inverse=True)
    rank = np.empty(first.size, dtype=np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(first.size)
    cls = rank[cls]
    n_cls = first.size
    rep = np.full(n_cls, r.n_states, dtype=np.int64)
    np.minimum.at(rep, cls, np.arange(r.n_states))
    is_rep = np.zeros(r.n_states, dtype=bool)
    is_rep[rep] = True
    rows = r.transitions[is_rep[r.transitions[:, 0]]]
    trans = np.stack((cls[rows[:, 0]], rows[:, 1], cls[rows[:, 2]]), axis=1)
    q = Automaton(n_cls, trans, sorted_unique(cls[r.marked]), int(cls[r.initial]),
                  alphabet=r.alphabet, controllable=r.controllable, name=name,
                  event_names=r.event_names)
    if numbering == "tct":
        return q
    return subautomaton(q, np.ones(n_cls, dtype=bool), name=name)
