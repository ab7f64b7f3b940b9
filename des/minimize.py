"""MINSTATE: the minimal-state automaton with the same closed and marked language."""
from __future__ import annotations

import numpy as np

from des._engine import bfs_order, gather_edges, sorted_unique
from des.automaton import Automaton
from des.reach import reachable, reverse_csr, subautomaton

__all__ = ["minstate", "equivalence_classes"]


# Moore rounds before switching to Hopcroft (deep automata, e.g. long chains,
# need as many Moore rounds as their longest shortest distinguishing string):
# log2(n) * max(MOORE_ROUNDS_PER_LOG2, m / HOPCROFT_EDGES_PER_ROUND). An
# incremental Moore round costs at least ~80 us of numpy calls (plus work on
# the predecessors of the states that moved); the Python Hopcroft about 1 us per
# edge and log2(n) (measured), so on large automata Moore may take many rounds
# before Hopcroft would have been cheaper.
MOORE_ROUNDS_PER_LOG2 = 50
HOPCROFT_EDGES_PER_ROUND = 200

# seed of the random class and event weights of the signature hash (any value
# gives the same result: hashing only proposes groupings, which are checked)
_HASH_SEED = 0x5EED_DE5
_MIX = np.uint64(0x9E3779B97F4A7C15)


def equivalence_classes(a: Automaton, method: str = "auto") -> np.ndarray:
    """Class id of each state under language equivalence, numbered by smallest member.

    Two states are equivalent when they agree on marking, on which events are
    defined, and their successors are equivalent. ``method="moore"`` refines the
    marking partition in Moore rounds, incrementally (see `_moore`);
    ``"hopcroft"`` runs Hopcroft's algorithm (smaller-half splitting);
    ``"auto"`` does Moore rounds and finishes with Hopcroft if they have not
    converged after ``log2(n) * max(MOORE_ROUNDS_PER_LOG2, m /
    HOPCROFT_EDGES_PER_ROUND)`` rounds (m transitions).
    """
    if method not in ("auto", "moore", "hopcroft"):
        raise ValueError(f"unknown method {method!r} (use 'auto', 'moore' or 'hopcroft')")
    n = a.n_states
    cls = a.marked_mask.astype(np.int64)
    if n == 0:
        return cls
    if method != "hopcroft":
        limit = int(np.log2(n + 2) * max(MOORE_ROUNDS_PER_LOG2,
                                         a.n_transitions / HOPCROFT_EDGES_PER_ROUND)) \
            if method == "auto" else None
        cls, done = _moore(a, limit)
        cls = _canonical(cls)
        if done and _is_stable(a, cls):
            return cls
    return _canonical(_hopcroft(a.table, cls))


def _canonical(cls: np.ndarray) -> np.ndarray:
    """Relabel classes 0, 1, ... in the order of their smallest member."""
    n = cls.size
    order = np.argsort(cls)
    ordered = cls[order]
    start = np.empty(n, dtype=bool)
    start[0] = True
    np.not_equal(ordered[1:], ordered[:-1], out=start[1:])
    group = np.cumsum(start) - 1                  # group of each sorted position
    first = np.minimum.reduceat(order, np.flatnonzero(start))   # smallest member
    rank = np.empty(first.size, dtype=np.int64)
    rank[np.argsort(first)] = np.arange(first.size)
    out = np.empty(n, dtype=np.int64)
    out[order] = rank[group]
    return out


def _segment_sums(values: np.ndarray, lens: np.ndarray) -> np.ndarray:
    """Wrapping uint64 sum of consecutive segments of the given lengths (empty -> 0)."""
    cs = np.zeros(values.size + 1, dtype=np.uint64)
    np.cumsum(values, out=cs[1:])
    ends = np.cumsum(lens)
    return cs[ends] - cs[ends - lens]


def _random_odd(rng: np.random.Generator, size: int) -> np.ndarray:
    return rng.integers(0, 1 << 63, size=size, dtype=np.uint64) * np.uint64(2) + np.uint64(1)


def _event_weights(a: Automaton, rng: np.random.Generator) -> np.ndarray:
    """The random weight of each transition's event."""
    alphabet = np.asarray(a.alphabet, dtype=np.int64)
    w = _random_odd(rng, alphabet.size)
    ev = a.transitions[:, 1]
    if alphabet.size and alphabet[-1] < 1 << 16:     # small codes: a lookup table
        lut = np.zeros(int(alphabet[-1]) + 1, dtype=np.uint64)
        lut[alphabet] = w
        return lut[ev]
    return w[np.searchsorted(alphabet, ev)]


def _moore(a: Automaton, limit: int | None) -> tuple[np.ndarray, bool]:
    """Moore refinement of the marking partition, incremental.

    Class ids are stable: a class that splits keeps its id for one part and the
    states of the other parts get new ids ("move"). Only the predecessors of
    the states that moved in a round can have a different signature (event ->
    successor class) in the next, so a round recomputes those alone: the ones
    whose signature still equals their class's stay, the others are grouped by
    signature into new classes. A class all of whose members were recomputed
    and none stayed keeps its id for its largest part.

    Signatures are compared by a 64-bit hash (sum over the edges of
    weight(event) * weight(successor class), random weights), which never
    separates equal signatures: the result is at least as coarse as language
    equivalence, and it is exactly that if it is stable, which `_is_stable`
    checks edge by edge at the end. (On a hash collision it is not, and
    Hopcroft finishes the refinement from it.) Returns (ids, converged); stops
    unconverged after `limit` rounds.
    """
    n = a.n_states
    tr = a.transitions
    indptr = a.indptr
    deg = np.diff(indptr)
    dst = np.ascontiguousarray(tr[:, 2])
    rng = np.random.default_rng(_HASH_SEED)
    ev_w = _event_weights(a, rng)
    rptr, rsrc = reverse_csr(n, indptr, dst)
    cap = 2 * n + 2                               # ids only grow on a split
    cls_w = _random_odd(rng, cap)
    cls = a.marked_mask.astype(np.int64)
    w_state = cls_w[cls]                          # weight of each state's class
    n_ids = 2
    size = np.zeros(cap, dtype=np.int64)
    size[:2] = np.bincount(cls, minlength=2)
    has_sig = np.zeros(cap, dtype=bool)          # class signature known (after round 1)
    sig_of = np.zeros(cap, dtype=np.uint64)

    nonempty = np.flatnonzero(deg)
    row_start = indptr[nonempty]
    m = dst.size
    everyone = np.arange(n, dtype=np.int64)
    affected = everyone
    rounds = 0
    while affected.size:
        if limit is not None and rounds >= limit:
            return cls, False
        rounds += 1
        if affected is everyone:
            sig = np.zeros(n, dtype=np.uint64)
            if m:
                sig[nonempty] = np.add.reduceat(w_state[dst] * ev_w, row_start)
        else:
            pos = gather_edges(indptr, affected)
            sig = _segment_sums(w_state[dst[pos]] * ev_w[pos], deg[affected])
        blk = cls[affected]
        mov = np.flatnonzero(~(has_sig[blk] & (sig == sig_of[blk])))
        if mov.size == 0:
            break
        m_blk, m_sig = blk[mov], sig[mov]
        grouped, starts = _group(m_blk, m_sig, cls_w)
        gid = np.cumsum(starts) - 1               # group of each grouped mover
        first = np.flatnonzero(starts)
        g_count = np.diff(np.append(first, mov.size))
        g_blk = m_blk[grouped[first]]
        g_sig = m_sig[grouped[first]]
        grouped = mov[grouped]                    # index into `affected`

        # a class left empty keeps its id for its largest part
        reuse = np.zeros(first.size, dtype=bool)
        by_cls = np.argsort(g_blk)
        c_blk = g_blk[by_cls]
        c_first = np.empty(first.size, dtype=bool)
        c_first[0] = True
        np.not_equal(c_blk[1:], c_blk[:-1], out=c_first[1:])
        c_starts = np.flatnonzero(c_first)
        emptied = size[c_blk[c_starts]] == np.add.reduceat(g_count[by_cls], c_starts)
        if emptied.any():
            # within each class, groups by decreasing size: the first is the largest
            c_of = np.cumsum(c_first) - 1
            key = c_of * (n + 1) + (n - g_count[by_cls])
            by_size = by_cls[np.argsort(key)]
            reuse[by_size[c_starts[emptied]]] = True

        fresh = np.flatnonzero(~reuse)
        g_id = g_blk.copy()
        g_id[fresh] = n_ids + np.arange(fresh.size)
        n_ids += fresh.size
        sig_of[g_id] = g_sig
        has_sig[g_id] = True
        np.subtract.at(size, g_blk[fresh], g_count[fresh])
        size[g_id[fresh]] = g_count[fresh]

        moved_g = ~reuse[gid]
        moved = affected[grouped[moved_g]]
        if moved.size == 0:
            break
        new_ids = g_id[gid[moved_g]]
        cls[moved] = new_ids
        w_state[moved] = cls_w[new_ids]
        # next: the predecessors of the moved states (all states if that is
        # most of the edges: recomputing a state that did not change is harmless)
        if int((rptr[moved + 1] - rptr[moved]).sum()) > m >> 2:
            affected = everyone
        else:
            affected = sorted_unique(rsrc[gather_edges(rptr, moved)]).astype(np.int64)
    return cls, True


def _group(blk: np.ndarray, sig: np.ndarray, cls_w: np.ndarray):
    """Order of the items grouped by (class, signature hash), and where groups start."""
    key = sig * _MIX + cls_w[blk]
    order = np.argsort(key)                       # (simd quicksort: far faster than lexsort)
    k, b = key[order], blk[order]
    starts = np.empty(order.size, dtype=bool)
    starts[0] = True
    np.not_equal(k[1:], k[:-1], out=starts[1:])
    if np.any(b[1:][~starts[1:]] != b[:-1][~starts[1:]]):   # key collision across classes
        order = np.lexsort((sig, blk))
        b, g = blk[order], sig[order]
        starts[1:] = (b[1:] != b[:-1]) | (g[1:] != g[:-1])
    return order, starts


def _is_stable(a: Automaton, cls: np.ndarray) -> bool:
    """Whether every state has the same (event, successor class) list as the
    smallest member of its class (classes numbered by smallest member)."""
    is_rep = _first_of_class(cls)
    others = np.flatnonzero(~is_rep)
    if others.size == 0:                          # all classes singletons
        return True
    rep = np.flatnonzero(is_rep)[cls[others]]    # smallest member of their class
    deg = np.diff(a.indptr)
    lens = deg[others]
    if not np.array_equal(lens, deg[rep]):
        return False
    pos = gather_edges(a.indptr, others)
    if pos.size == 0:
        return True
    other = pos - np.repeat(a.indptr[others] - a.indptr[rep], lens)
    ev, dst = a.transitions[:, 1], a.transitions[:, 2]
    return bool(np.array_equal(ev[pos], ev[other])
                and np.array_equal(cls[dst[pos]], cls[dst[other]]))


def _first_of_class(cls: np.ndarray) -> np.ndarray:
    """Mask of the smallest member of each class (classes numbered by smallest
    member: the states whose class exceeds every class seen before)."""
    first = np.empty(cls.size, dtype=bool)
    first[0] = True
    np.greater(cls[1:], np.maximum.accumulate(cls)[:-1], out=first[1:])
    return first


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
    if numbering == "bfs":
        # BFS order from the initial state: the reachable states, and the
        # numbering of the result when nothing is merged
        order = bfs_order(a.indptr, a.transitions[:, 2], a.initial)
        reach = np.sort(order)
    else:
        reach = reachable(a)
    # all reachable: TCT's compaction is the identity
    r = a if reach.size == a.n_states else subautomaton(a, reach, name=name, numbering="tct")
    cls = equivalence_classes(r)          # numbered by smallest member, as TCT does
    n_cls = int(cls.max()) + 1
    if n_cls == r.n_states:               # already minimal: cls is the identity
        q = r.with_(name=name, state_names=None)
    else:
        # the representative of a class is its smallest member
        is_rep = _first_of_class(cls)
        rows = r.transitions[is_rep[r.transitions[:, 0]]]
        # representatives are increasing with their class: rows stay sorted
        trans = np.stack((cls[rows[:, 0]], rows[:, 1], cls[rows[:, 2]]), axis=1)
        q = Automaton(n_cls, trans, sorted_unique(cls[r.marked]), int(cls[r.initial]),
                      alphabet=r.alphabet, controllable=r.controllable, name=name,
                      event_names=r.event_names, _trusted=True)
    if numbering == "tct":
        return q
    if q.transitions is a.transitions:            # q is `a`: its BFS order is known
        return _bfs_renumbered(q, a.indptr, order)
    if q.transitions is r.transitions:
        return _bfs_renumbered(q, r.indptr)
    return _bfs_renumbered(q, q.indptr)


def _bfs_renumbered(q: Automaton, indptr: np.ndarray, order: np.ndarray | None = None):
    """`q` (all states reachable; CSR row pointer `indptr`; BFS `order` if known)
    renumbered in BFS order, as ``subautomaton(q, everything)`` numbers it."""
    if order is None:
        order = bfs_order(indptr, q.transitions[:, 2], q.initial)
    if np.array_equal(order, np.arange(q.n_states)):
        return q                                  # already in BFS order
    number = np.empty(q.n_states, dtype=np.int64)
    number[order] = np.arange(order.size)
    pos = gather_edges(indptr, order)
    trans = np.empty((pos.size, 3), dtype=np.int64)
    trans[:, 0] = np.repeat(np.arange(order.size), np.diff(indptr)[order])
    trans[:, 1] = q.transitions[pos, 1]
    trans[:, 2] = number[q.transitions[pos, 2]]
    return Automaton(q.n_states, trans, number[q.marked], 0, alphabet=q.alphabet,
                     controllable=q.controllable, name=q.name, event_names=q.event_names,
                     _trusted=True)
