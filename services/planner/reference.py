"""Reference shortest paths on the map's grid: 8-connected A* (numpy + heapq) followed by
any-angle smoothing (line-of-sight shortcuts over the same free cells).

Why: the benchmark compares OMPL's path length to the shortest path on the same map, and
the planner uses the grid's connected components to answer "unreachable" at once instead
of spending its budget.  The free space here is the footprint-free space at ANY yaw (a
relaxation of the SE(2) problem), so the reference is at most as long as any valid
SE(2) path's projection, up to grid discretisation.
"""

from __future__ import annotations

import heapq
import math
from collections import OrderedDict

import numpy as np
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from services.planner.heightmap import TraversabilityMap

_MOVES = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]


def components(tmap: TraversabilityMap) -> np.ndarray:
    """Label of each cell's 8-connected component of the any-yaw free space (0 = not free).

    Neighbouring free cells are always within a climbable step of each other (a free cell
    is terrain_ok, whose step to every neighbour is <= climb), so connectivity of the free
    cells is connectivity under the step rule."""
    labels, _ = ndimage.label(tmap.free_any_yaw(), structure=np.ones((3, 3), bool))
    return labels


def astar(free: np.ndarray, start: tuple[int, int], goal: tuple[int, int]) -> list[tuple[int, int]] | None:
    """Cells (row, col) of a shortest 8-connected path over `free`, or None."""
    ny, nx = free.shape
    if not (free[start] and free[goal]):
        return None
    gj, gi = goal
    g = np.full(free.shape, np.inf)
    parent = np.full(free.shape + (2,), -1, np.int64)
    closed = np.zeros(free.shape, bool)
    g[start] = 0.0
    sq2 = math.sqrt(2.0)

    def h(j, i):  # octile distance: admissible and consistent on an 8-grid
        dj, di = abs(j - gj), abs(i - gi)
        return (dj + di) + (sq2 - 2.0) * min(dj, di)

    heap = [(h(*start), 0.0, start)]
    while heap:
        _, gc, (j, i) = heapq.heappop(heap)
        if closed[j, i]:
            continue
        closed[j, i] = True
        if (j, i) == goal:
            break
        for dj, di in _MOVES:
            nj, ni = j + dj, i + di
            if not (0 <= nj < ny and 0 <= ni < nx) or closed[nj, ni] or not free[nj, ni]:
                continue
            if dj and di and not (free[j + dj, i] and free[j, i + di]):
                continue  # no corner cutting
            ng = gc + (sq2 if dj and di else 1.0)
            if ng < g[nj, ni]:
                g[nj, ni] = ng
                parent[nj, ni] = (j, i)
                heapq.heappush(heap, (ng + h(nj, ni), ng, (nj, ni)))
    if not closed[goal]:
        return None
    path = [goal]
    while path[-1] != start:
        path.append(tuple(int(v) for v in parent[path[-1]]))
    return path[::-1]


def line_of_sight(free: np.ndarray, a: tuple[int, int], b: tuple[int, int]) -> bool:
    """All cells a straight segment between two cell centres passes are free (sampled at a
    quarter cell, with the cells on both sides where it runs along a cell boundary)."""
    (j0, i0), (j1, i1) = a, b
    n = 4 * max(abs(j1 - j0), abs(i1 - i0)) + 1
    t = _steps(n)
    jj = (j0 + 0.5) + (j1 - j0) * t
    ii = (i0 + 0.5) + (i1 - i0) * t
    lo_j, hi_j = np.floor(jj - 1e-9).astype(np.int64), np.floor(jj + 1e-9).astype(np.int64)
    lo_i, hi_i = np.floor(ii - 1e-9).astype(np.int64), np.floor(ii + 1e-9).astype(np.int64)
    return bool(free[lo_j, lo_i].all() and free[hi_j, hi_i].all()
                and free[lo_j, hi_i].all() and free[hi_j, lo_i].all())


_STEPS: dict[int, np.ndarray] = {}


def _steps(n: int) -> np.ndarray:
    t = _STEPS.get(n)
    if t is None:
        t = _STEPS[n] = np.linspace(0.0, 1.0, n + 1)
    return t


def smooth(free: np.ndarray, cells: list[tuple[int, int]], passes: int = 3) -> list[tuple[int, int]]:
    """Any-angle shortening of a grid path: greedy line-of-sight pruning, then `passes`
    rounds that slide every kept vertex along the original path to where it makes the
    polyline shortest while both neighbours stay visible (string pulling)."""
    if len(cells) <= 2:
        return list(cells)
    keep = [0]
    k = 0
    last = len(cells) - 1
    while k < last:
        # the furthest visible path cell, found by galloping then bisecting (visibility is
        # nearly monotone along a shortest grid path; the sliding passes below fix the rest)
        lo, step = k + 1, 1
        while lo + step <= last and line_of_sight(free, cells[k], cells[lo + step]):
            lo += step
            step *= 2
        hi = min(lo + step, last + 1)  # first index known (or assumed) not visible
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if line_of_sight(free, cells[k], cells[mid]):
                lo = mid
            else:
                hi = mid
        keep.append(lo)
        k = lo
    pts = np.asarray(cells, float)
    for _ in range(passes):
        moved = False
        for n in range(1, len(keep) - 1):
            a, b = keep[n - 1], keep[n + 1]
            pa, pb = pts[a], pts[b]
            cand = np.arange(a + 1, b)
            cost = np.hypot(*(pts[cand] - pa).T) + np.hypot(*(pts[cand] - pb).T)
            for c in cand[np.argsort(cost, kind="stable")]:
                if c == keep[n]:
                    break
                if line_of_sight(free, cells[a], cells[c]) and line_of_sight(free, cells[c], cells[b]):
                    keep[n] = int(c)
                    moved = True
                    break
        # drop vertices that became unnecessary
        pruned = [keep[0]]
        for n in range(1, len(keep) - 1):
            if not line_of_sight(free, cells[pruned[-1]], cells[keep[n + 1]]):
                pruned.append(keep[n])
        pruned.append(keep[-1])
        keep = pruned
        if not moved:
            break
    return [cells[k] for k in keep]


def cells_length(tmap: TraversabilityMap, cells: list[tuple[int, int]]) -> float:
    """Planar (x, y) length in metres of a polyline through cell centres."""
    if len(cells) < 2:
        return 0.0
    c = np.asarray(cells, float)
    return float(np.hypot(*np.diff(c, axis=0).T).sum() * tmap.resolution)


class GridGraph:
    """The any-yaw free cells as a 16-connected weighted graph (no corner cutting), for
    fast shortest paths with scipy's Dijkstra (a grid path at most ~3 % longer than the
    Euclidean shortest, against ~8 % for the 8-connected `astar`; ~100x faster)."""

    def __init__(self, tmap: TraversabilityMap, max_goals: int = 8):
        self.map = tmap
        self.max_goals = max_goals
        self._fields: OrderedDict[int, np.ndarray] = OrderedDict()
        self.free = free = tmap.free_any_yaw()
        ny, nx = free.shape
        self.index = np.full(free.shape, -1, np.int64)
        jj, ii = np.nonzero(free)
        self.cells = np.stack([jj, ii], axis=1)
        self.index[jj, ii] = np.arange(len(jj))
        rows, cols, w = [], [], []
        # 16-connected: the 8 neighbours and the 8 knight moves, each allowed only when the
        # cells it passes are free (no corner cutting)
        moves = {(0, 1): [], (1, 0): [], (1, 1): [(1, 0), (0, 1)], (1, -1): [(1, 0), (0, -1)],
                 (1, 2): [(0, 1), (1, 1)], (2, 1): [(1, 0), (1, 1)],
                 (1, -2): [(0, -1), (1, -1)], (2, -1): [(1, 0), (1, -1)]}
        for (dj, di), via in moves.items():
            j2, i2 = jj + dj, ii + di
            inside = np.flatnonzero((j2 >= 0) & (j2 < ny) & (i2 >= 0) & (i2 < nx))
            ok = free[j2[inside], i2[inside]]
            for vj, vi in via:
                ok &= free[jj[inside] + vj, ii[inside] + vi]
            a = inside[ok]
            rows.append(self.index[jj[a], ii[a]])
            cols.append(self.index[j2[a], i2[a]])
            w.append(np.full(len(a), math.hypot(dj, di)))
        n = len(jj)
        r, c, ww = np.concatenate(rows), np.concatenate(cols), np.concatenate(w)
        # both directions stored, so Dijkstra runs directed (no conversion per query)
        self.graph = csr_matrix((np.concatenate([ww, ww]), (np.concatenate([r, c]), np.concatenate([c, r]))),
                                shape=(n, n))

    def cell_path(self, start: tuple[int, int], goal: tuple[int, int]) -> list[tuple[int, int]] | None:
        """Shortest 16-connected cell path.  Dijkstra runs FROM THE GOAL and its predecessor
        tree is kept for the last few goals (robots ask for the same places again and
        again), so a repeated goal costs only the walk along the tree."""
        s, g = int(self.index[start]), int(self.index[goal])
        if s < 0 or g < 0:
            return None
        pred = self._fields.get(g)
        if pred is None:
            dist, pred = dijkstra(self.graph, directed=True, indices=g, return_predecessors=True)
            self._fields[g] = pred
            while len(self._fields) > self.max_goals:
                self._fields.popitem(last=False)
        else:
            self._fields.move_to_end(g)
        if s != g and pred[s] < 0:
            return None
        path = [s]
        while path[-1] != g:
            path.append(int(pred[path[-1]]))
        return [tuple(int(v) for v in self.cells[k]) for k in path]

    def forget(self) -> None:
        """Drop the cached goal trees (benchmarks measure the cold case with this)."""
        self._fields.clear()


def shortest(tmap: TraversabilityMap, start_xy, goal_xy, graph: GridGraph | None = None) -> dict | None:
    """The reference: 8-connected grid shortest length, its any-angle-smoothed length and the
    smoothed polyline (x, y).  With `graph`, Dijkstra over it; without, heapq A*."""
    free = tmap.free_any_yaw() if graph is None else graph.free
    s = tuple(int(v) for v in tmap.cell(*start_xy))
    g = tuple(int(v) for v in tmap.cell(*goal_xy))
    cells = astar(free, s, g) if graph is None else graph.cell_path(s, g)
    if cells is None:
        return None
    sm = smooth(free, cells)
    xs, ys = tmap.centre(np.array([c[0] for c in sm]), np.array([c[1] for c in sm]))
    return {"grid_length": cells_length(tmap, cells), "smoothed_length": cells_length(tmap, sm),
            "polyline": np.stack([xs, ys], axis=1), "cells": len(cells)}
