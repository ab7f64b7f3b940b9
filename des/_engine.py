"""Vectorised graph machinery shared by the operations (private).

Two pieces:

* `explore`: breadth-first construction of a product of automata whose states
  are mixed-radix integer codes, expanded level by level and event by event over
  whole arrays (no Python loop over states or transitions). States are numbered
  in order of discovery, the events of a state taken in increasing code order,
  which is TCT's numbering.
* CSR helpers: gathering the out-edges of a frontier, and multi-source BFS over a
  (possibly reversed) CSR graph restricted to a mask.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

# Above this many product codes the dense code->index table is replaced by a
# sorted-array map (slower, but memory proportional to the reachable states).
DENSE_CODE_LIMIT = 1 << 27
# Target number of (state, event) cells expanded at once.
CHUNK_CELLS = 1 << 22


def sorted_unique(values) -> np.ndarray:
    """Sorted distinct values. Same as np.unique, which in numpy 2.3+ goes through
    a hash table that is up to ~100x slower than sorting on large int arrays."""
    arr = np.sort(np.asarray(values).ravel())
    if arr.size < 2:
        return arr
    keep = np.empty(arr.size, dtype=bool)
    keep[0] = True
    np.not_equal(arr[1:], arr[:-1], out=keep[1:])
    return arr[keep]


def gather_edges(indptr: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Positions of all CSR entries of `rows`, row after row, in row order."""
    starts = indptr[rows]
    lens = indptr[rows + 1] - starts
    total = int(lens.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    ends = np.cumsum(lens)
    shift = np.repeat(starts - (ends - lens), lens)
    return np.arange(total, dtype=np.int64) + shift


def bfs_mask(indptr: np.ndarray, nbrs: np.ndarray, sources: np.ndarray,
             allowed: np.ndarray | None = None, keep_sources: bool = False) -> np.ndarray:
    """States reachable from `sources` along the CSR graph, staying in `allowed`.

    Sources outside `allowed` are dropped unless `keep_sources`. Returns a
    boolean mask (sources included).
    """
    n = len(indptr) - 1
    seen = np.zeros(n, dtype=bool)
    frontier = sorted_unique(np.asarray(sources, dtype=np.int64))
    if allowed is not None and not keep_sources:
        frontier = frontier[allowed[frontier]]
    seen[frontier] = True
    stamp = np.empty(n, dtype=np.int64)
    while frontier.size:
        cand = nbrs[gather_edges(indptr, frontier)]
        cand = cand[~seen[cand]]
        if allowed is not None:
            cand = cand[allowed[cand]]
        if cand.size == 0:
            break
        # keep one occurrence of each candidate without sorting
        pos = np.arange(cand.size, dtype=np.int64)
        stamp[cand] = pos
        frontier = cand[stamp[cand] == pos].astype(np.int64)
        seen[frontier] = True
    return seen


def bfs_order(indptr: np.ndarray, nbrs: np.ndarray, start: int,
              allowed: np.ndarray | None = None) -> np.ndarray:
    """States reachable from `start` in TCT order (BFS, CSR rows in edge order).

    The CSR rows must list each state's edges by increasing event code. Returns
    the state ids in order of discovery.
    """
    if allowed is not None and not allowed[start]:
        return np.zeros(0, dtype=np.int64)
    n = len(indptr) - 1
    number = np.full(n, -1, dtype=np.int64)
    number[start] = 0
    order = [np.array([start], dtype=np.int64)]
    count = 1
    frontier = order[0]
    while frontier.size:
        cand = nbrs[gather_edges(indptr, frontier)]
        cand = cand[number[cand] < 0]
        if allowed is not None:
            cand = cand[allowed[cand]]
        if cand.size == 0:
            break
        uniq, first = np.unique(cand, return_index=True)
        new = uniq[np.argsort(first, kind="stable")].astype(np.int64)
        number[new] = np.arange(count, count + new.size)
        count += new.size
        order.append(new)
        frontier = new
    return np.concatenate(order)


class _DenseIndex:
    def __init__(self, space: int, dtype):
        self.table = np.full(space, -1, dtype=dtype)

    def lookup(self, codes):
        return self.table[codes]

    def add(self, codes, start):
        self.table[codes] = np.arange(start, start + codes.size, dtype=self.table.dtype)


class _SortedIndex:
    def __init__(self):
        self.keys = np.zeros(0, dtype=np.int64)
        self.vals = np.zeros(0, dtype=np.int64)

    def lookup(self, codes):
        if self.keys.size == 0:
            return np.full(codes.shape, -1, dtype=np.int64)
        pos = np.searchsorted(self.keys, codes)
        pos[pos == self.keys.size] = 0
        hit = self.keys[pos] == codes
        return np.where(hit, self.vals[pos], -1)

    def add(self, codes, start):
        # two sorted runs: the stable sort (timsort) merges them in linear time
        own = np.argsort(codes, kind="stable")
        keys = np.concatenate((self.keys, codes[own]))
        vals = np.concatenate((self.vals, start + own))
        order = np.argsort(keys, kind="stable")
        self.keys, self.vals = keys[order], vals[order]


@dataclass
class Exploration:
    """A product explored in TCT order.

    codes[i]: product code of state i; state of component c is
    ``(codes // radix[c]) % sizes[c]``. Out-edges of state i are entries
    ``indptr[i]:indptr[i+1]`` of `cols` (event column) and `dst`, by increasing
    event. `pruned[i]` is True for states that were not expanded.
    """
    sizes: list[int]
    radix: np.ndarray
    codes: np.ndarray
    indptr: np.ndarray
    cols: np.ndarray
    dst: np.ndarray
    pruned: np.ndarray

    @property
    def n_states(self) -> int:
        return int(self.codes.size)

    def component_states(self, c: int, codes: np.ndarray | None = None) -> np.ndarray:
        codes = self.codes if codes is None else codes
        return (codes // self.radix[c]) % self.sizes[c]

    def src(self) -> np.ndarray:
        return np.repeat(np.arange(self.n_states, dtype=np.int32),
                         np.diff(self.indptr)).astype(np.int32)


def mixed_radix(sizes: Sequence[int]) -> np.ndarray:
    radix = np.ones(len(sizes), dtype=np.int64)
    space = 1
    for c in range(len(sizes) - 1, -1, -1):
        radix[c] = space
        space *= int(sizes[c])
        if space >= 1 << 62:
            raise OverflowError("product state space does not fit in 62 bits")
    return radix


def explore(sizes: Sequence[int], tables: Sequence[np.ndarray],
            participants: Sequence[Sequence[int]], initial: Sequence[int],
            prune: Callable[[list[np.ndarray]], np.ndarray] | None = None,
            progress: Callable[[int, int], None] | None = None) -> Exploration:
    """Breadth-first product construction.

    sizes[c]: number of states of component c; tables[c]: its dense successor
    table over the K global events (column k = k-th event in increasing code),
    -1 where undefined; participants[k]: components that take part in event k
    (the others keep their state). An event is enabled when every participant
    has it defined. `prune(states)` gets the component states of a frontier and
    returns True where a state must not be expanded (kept as a leaf).
    """
    k_events = len(participants)
    radix = mixed_radix(sizes)
    space = int(np.prod([int(s) for s in sizes], dtype=object))
    index = _DenseIndex(space, np.int32 if space < 1 << 31 else np.int64) \
        if space <= DENSE_CODE_LIMIT else _SortedIndex()
    code_dtype = np.int32 if space < 1 << 31 else np.int64
    n_comp = len(sizes)
    # every component in every event (MEET, SUPCON): one gather per component
    # covers all events at once; otherwise loop over events, participants only
    all_in = all(len(p) == n_comp for p in participants)
    if all_in:
        tables = [np.ascontiguousarray(t, dtype=code_dtype) for t in tables]
    else:
        tables = [np.ascontiguousarray(t, dtype=np.int64) for t in tables]
    init_code = int(sum(int(s) * int(r) for s, r in zip(initial, radix)))
    first = np.array([init_code], dtype=np.int64)
    index.add(first, 0)
    code_levels = [first]
    count = 1
    counts_parts, cols_parts, dst_parts, pruned_parts = [], [], [], []
    frontier = first
    chunk_rows = max(1, CHUNK_CELLS // max(1, k_events))
    col_dtype = np.int16 if k_events < 1 << 15 else np.int32
    while frontier.size:
        level_new = []
        for lo in range(0, frontier.size, chunk_rows):
            f = frontier[lo:lo + chunk_rows]
            states = [(f // radix[c]) % sizes[c] for c in range(len(sizes))]
            if prune is not None:
                stop = np.asarray(prune(states), dtype=bool)
            else:
                stop = np.zeros(f.size, dtype=bool)
            pruned_parts.append(stop)
            live = ~stop
            if all_in:
                grid = np.zeros((f.size, k_events), dtype=code_dtype)
                valid = np.repeat(live[:, None], k_events, axis=1)
                for c in range(n_comp):
                    succ = tables[c][states[c]]
                    valid &= succ >= 0
                    if radix[c] != 1:
                        succ *= code_dtype(radix[c])
                    grid += succ
                    del succ
            else:
                grid = np.full((f.size, k_events), -1, dtype=np.int64)
                for k in range(k_events):
                    ok = live.copy()
                    delta = np.zeros(f.size, dtype=np.int64)
                    for c in participants[k]:
                        t = tables[c][states[c], k]
                        ok &= t >= 0
                        delta += (t - states[c]) * radix[c]
                    grid[ok, k] = f[ok] + delta[ok]
                valid = grid >= 0
            counts_parts.append(valid.sum(axis=1))
            cols = np.nonzero(valid)[1]
            dcodes = grid[valid].astype(np.int64, copy=False)
            del grid, valid
            idx = index.lookup(dcodes)
            unknown = idx < 0
            if unknown.any():
                cand = dcodes[unknown]
                uniq, firstpos, inverse = np.unique(cand, return_index=True,
                                                    return_inverse=True)
                order = np.argsort(firstpos, kind="stable")
                new = uniq[order]
                rank = np.empty(order.size, dtype=np.int64)
                rank[order] = np.arange(order.size)
                index.add(new, count)
                idx = idx.astype(np.int64, copy=False)
                idx[unknown] = count + rank[inverse.ravel()]
                count += new.size
                level_new.append(new)
            cols_parts.append(cols.astype(col_dtype))
            dst_parts.append(idx.astype(np.int32 if count < 1 << 31 else np.int64))
        frontier = np.concatenate(level_new) if level_new else np.zeros(0, dtype=np.int64)
        code_levels.append(frontier)
        if progress is not None:
            progress(count, int(frontier.size))
    codes = np.concatenate(code_levels)
    counts = np.concatenate(counts_parts) if counts_parts else np.zeros(0, dtype=np.int64)
    indptr = np.zeros(codes.size + 1, dtype=np.int64)
    np.cumsum(counts, out=indptr[1:])
    cols = np.concatenate(cols_parts) if cols_parts else np.zeros(0, dtype=col_dtype)
    dst = np.concatenate(dst_parts) if dst_parts else np.zeros(0, dtype=np.int32)
    pruned = np.concatenate(pruned_parts) if pruned_parts else np.zeros(0, dtype=bool)
    return Exploration(list(int(s) for s in sizes), radix, codes, indptr, cols, dst, pruned)


def discovery_trace(ex: Exploration, target: int) -> list[int]:
    """Event columns of the BFS-tree path from state 0 to `target` (a shortest string)."""
    if target == 0:
        return []
    src = ex.src()
    uniq, first = np.unique(ex.dst, return_index=True)
    parent_edge = np.full(ex.n_states, -1, dtype=np.int64)
    parent_edge[uniq] = first
    path = []
    state = int(target)
    while state != 0:
        e = int(parent_edge[state])
        path.append(int(ex.cols[e]))
        state = int(src[e])
    return path[::-1]
