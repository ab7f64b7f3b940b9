"""SE(2) path planning with OMPL over a TraversabilityMap.

* State validity: one lookup in the footprint-free grid of the state's yaw bin.
* Motion validity (a custom ob.MotionValidator): every (cell, yaw bin) pair the straight
  motion passes, found exactly from its grid-line and bin-boundary crossings, must be
  footprint-free, and no height jump between consecutive cells on the way may exceed the
  climbable step, so stairs are usable and walls are not.  Exact means a piece of a valid
  motion is valid, so densified waypoints stay valid.
* Planning: BIT* (asymptotically optimal) with the path-length objective, run in slices
  of the time budget; after each improvement a copy is simplified by OMPL's
  PathSimplifier, and the search stops once the simplified path is within `good_enough`
  of the map's lower bound (the any-angle grid reference of reference.py) or when the
  budget is spent.
* Output: waypoints at most `waypoint_spacing` apart with the surface height under them,
  turned to face the direction of travel wherever the footprint allows (_face_travel),
  each waypoint and segment checked once more.

Unreachable goals are answered from the map's connected components before OMPL runs.
Failures carry a code and a sentence: see REASONS.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from services.planner import reference
from services.planner.heightmap import TraversabilityMap

#: failure codes of a plan (the `code` of a PlanReply), each with what it means
REASONS = {
    "bad_budget": "budget_s is not a positive number of seconds",
    "start_outside_map": "the start is outside the map's extent",
    "goal_outside_map": "the goal is outside the map's extent",
    "start_in_obstacle": "the robot's footprint at the start overlaps a wall, an edge or a drop",
    "goal_in_obstacle": "the robot's footprint at the goal overlaps a wall, an edge or a drop at every yaw",
    "unreachable": "the goal's free region is not connected to the start's",
    "timeout": "no path found within the time budget",
    "internal": "a planner fault (a path that failed its own final check); please report",
}


class PlanFailure(Exception):
    def __init__(self, code: str, detail: str):
        super().__init__(f"{code}: {detail}")
        self.code = code
        self.detail = detail


@dataclass
class Waypoint:
    x: float
    y: float
    z: float
    yaw: float


@dataclass
class PlanResult:
    ok: bool
    waypoints: list[Waypoint] = field(default_factory=list)
    length: float = 0.0          # planar (x, y) length of the path, m
    code: str = ""
    reason: str = ""
    plan_s: float = 0.0          # wall time of the whole query
    solve_s: float = 0.0         # of which inside OMPL's solve
    reference_length: float = 0.0  # the any-angle grid lower bound used to stop early
    start_offset: float = 0.0    # m from the asked start to the free pose planned from (start_tolerance)
    #: wall time per phase: checks, reference, setup, solve, simplify, post
    timings: dict[str, float] = field(default_factory=dict)

    @classmethod
    def failure(cls, code: str, detail: str, t0: float) -> "PlanResult":
        return cls(ok=False, code=code, reason=f"{code}: {detail}", plan_s=time.perf_counter() - t0)


_ENDS = np.array([0.0, 1.0])


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _wrap_yaw(yaw: float | None) -> float | None:
    """A request's yaw in [-pi, pi) (None, and a non-finite yaw the end checks refuse, as given)."""
    return _wrap(yaw) if yaw is not None and math.isfinite(yaw) else yaw


class Planner:
    """Plans on one map; reuse it across queries (the OMPL space is rebuilt per query,
    the map arrays are shared)."""

    def __init__(self, tmap: TraversabilityMap, *, waypoint_spacing: float = 0.2,
                 good_enough: float = 1.05, yaw_weight: float = 0.3, slice_s: float = 0.05,
                 simplify_s: float = 0.05, samples_per_batch: int = 0):
        self.map = tmap
        self.spacing = waypoint_spacing
        self.good_enough = good_enough
        self.yaw_weight = yaw_weight
        self.slice_s = slice_s
        self.simplify_s = simplify_s
        self.samples_per_batch = samples_per_batch
        self.labels = reference.components(tmap)
        self.graph = reference.GridGraph(tmap)
        self._free = tmap.free
        self._height = tmap.height
        self._climb = tmap.params.robot.climb
        self._bin_width = math.pi / tmap.params.yaw_bins

    # --- validity (used by OMPL and by the final check) ---------------------------------
    def state_valid(self, x: float, y: float, yaw: float) -> bool:
        m = self.map
        i = math.floor((x - m.x0) / m.resolution)
        j = math.floor((y - m.y0) / m.resolution)
        ny, nx = m.shape
        if not (0 <= i < nx and 0 <= j < ny):
            return False
        k = int(round((yaw % math.pi) / self._bin_width)) % m.params.yaw_bins
        return bool(self._free[k, j, i])

    def segment_cells(self, a: tuple[float, float, float], b: tuple[float, float, float]):
        """(yaw bin, row, col) of every (cell, yaw bin) pair the straight SE(2) motion a -> b
        passes (yaw the short way round), in order, or None if it leaves the grid.

        Exact: the ends, and the midpoint of every interval between two crossings of a
        grid line or a yaw-bin boundary, so a piece of a valid segment is valid too (the
        waypoints of a densified path stay valid).  Lean numpy: this runs thousands of
        times per plan."""
        m = self.map
        res, w = m.resolution, self._bin_width
        ny, nx = m.shape
        fx0, fy0 = (a[0] - m.x0) / res, (a[1] - m.y0) / res
        fx1, fy1 = (b[0] - m.x0) / res, (b[1] - m.y0) / res
        if not (0 <= fx0 < nx and 0 <= fx1 < nx and 0 <= fy0 < ny and 0 <= fy1 < ny):
            return None  # the grid is convex: inside at both ends means inside all along
        dyaw = _wrap(b[2] - a[2])
        parts = [_ENDS]
        for p0, p1 in ((fx0, fx1), (fy0, fy1)):
            if p1 != p0:
                lo, hi = (p0, p1) if p0 < p1 else (p1, p0)
                k = np.arange(math.ceil(lo), math.floor(hi) + 1)
                if k.size:
                    parts.append((k - p0) / (p1 - p0))
        g0 = a[2] / w - 0.5
        if dyaw != 0.0:
            g1 = g0 + dyaw / w
            lo, hi = (g0, g1) if g0 < g1 else (g1, g0)
            k = np.arange(math.ceil(lo), math.floor(hi) + 1)
            if k.size:
                parts.append((k - g0) / (g1 - g0))
        if len(parts) == 1:
            t = _ENDS
        else:
            t = np.concatenate(parts)
            t.sort()
            t = np.clip(t, 0.0, 1.0, out=t)
            mid = 0.5 * (t[1:] + t[:-1])
            t = np.concatenate([t, mid])
            t.sort()
        i = (fx0 + (fx1 - fx0) * t).astype(np.int64)
        j = (fy0 + (fy1 - fy0) * t).astype(np.int64)
        yaw = a[2] + dyaw * t
        kbin = np.rint(np.mod(yaw, math.pi) / w).astype(np.int64) % m.params.yaw_bins
        return kbin, j, i

    def motion_valid(self, a: tuple[float, float, float], b: tuple[float, float, float]) -> bool:
        """Every footprint along a -> b fits, and no height jump between consecutive cells
        on the way exceeds the climbable step."""
        cells = self.segment_cells(a, b)
        if cells is None:
            return False
        k, j, i = cells
        if not self._free[k, j, i].all():
            return False
        z = self._height[j, i]
        return bool(np.all(np.abs(np.diff(z)) <= self._climb))

    # --- planning ----------------------------------------------------------------------
    def plan(self, start: tuple[float, float, float | None], goal: tuple[float, float, float | None],
             budget_s: float, start_tolerance: float = 0.0) -> PlanResult:
        """A path from start to goal, (x, y, yaw or None).  With start_tolerance > 0 a start
        whose footprint does not fit (a robot that drifted against the belt while docking)
        is replaced by the nearest free pose within that distance; the path then begins
        with the asked start, and its first motion (to that free pose) is the one motion
        not checked against the map: see PlanResult.start_offset."""
        t0 = time.perf_counter()
        # any finite yaw means the heading it names; OMPL's SE(2) takes only [-pi, pi]
        start, goal = (tuple(p[:2]) + (_wrap_yaw(p[2]),) for p in (start, goal))
        try:
            if start_tolerance > 0 and self._start_blocked(start):
                snapped = self._snap(start, start_tolerance)
                if snapped is None:
                    raise PlanFailure("start_in_obstacle",
                                      f"the footprint at start ({start[0]:.3f}, {start[1]:.3f}) overlaps a wall, "
                                      f"an edge or a drop, and no free pose is within {start_tolerance:.2f} m"
                                      f"{self._nearest_hint(start[0], start[1])}")
                res = self._plan(snapped, goal, budget_s, t0)
                x, y, yaw = start
                first = Waypoint(float(x), float(y), float(self.map.surface(x, y)),
                                 float(snapped[2] if yaw is None else yaw))
                res.waypoints.insert(0, first)
                res.start_offset = math.hypot(snapped[0] - x, snapped[1] - y)
                res.length += res.start_offset
                return res
            return self._plan(start, goal, budget_s, t0)
        except PlanFailure as f:
            return PlanResult.failure(f.code, f.detail, t0)

    def _start_blocked(self, start) -> bool:
        x, y, yaw = start
        if not (math.isfinite(x) and math.isfinite(y)) or not self.map.contains(x, y):
            return False  # reported as outside the map, not snapped
        if yaw is not None:
            return not self.state_valid(x, y, yaw)
        return not any(self.state_valid(x, y, k * self._bin_width) for k in range(self.map.params.yaw_bins))

    def _snap(self, start, radius: float) -> tuple[float, float, float] | None:
        """The free pose nearest to start within radius (distance + 0.3 m per rad of turn,
        the same yaw weight as the planner's metric), or None."""
        m = self.map
        x, y, yaw = start
        r = int(math.ceil(radius / m.resolution)) + 1
        j0, i0 = (int(v) for v in m.cell(x, y))
        ny, nx = m.shape
        jj, ii = np.mgrid[max(0, j0 - r):min(ny, j0 + r + 1), max(0, i0 - r):min(nx, i0 + r + 1)]
        cx, cy = m.centre(jj, ii)
        d = np.hypot(cx - x, cy - y)
        best, best_cost = None, math.inf
        for k in range(m.params.yaw_bins):
            ok = m.free[k, jj, ii] & (d <= radius)
            if not ok.any():
                continue
            a = k * self._bin_width
            turn = 0.0 if yaw is None else min(abs(_wrap(a - yaw)), abs(_wrap(a + math.pi - yaw)))
            cost = np.where(ok, d, np.inf) + self.yaw_weight * turn
            n = int(np.argmin(cost))
            if cost.flat[n] < best_cost:
                best_cost = float(cost.flat[n])
                c = a if yaw is None or abs(_wrap(a - yaw)) <= abs(_wrap(a + math.pi - yaw)) else _wrap(a + math.pi)
                best = (float(cx.flat[n]), float(cy.flat[n]), float(_wrap(c)))
        return best

    def _check_end(self, what: str, p: tuple[float, float, float | None], toward: tuple[float, float]):
        """Validate one end; return the yaws to use (given yaw, or all free yaw bins ordered
        by closeness to the heading toward the other end)."""
        x, y, yaw = p
        m = self.map
        if not (math.isfinite(x) and math.isfinite(y)) or not m.contains(x, y):
            xmin, xmax, ymin, ymax = m.extent
            raise PlanFailure(f"{what}_outside_map",
                              f"{what} ({x:.3f}, {y:.3f}) is outside the map "
                              f"x in [{xmin:.2f}, {xmax:.2f}), y in [{ymin:.2f}, {ymax:.2f})")
        if yaw is not None:
            if not self.state_valid(x, y, yaw):
                raise PlanFailure(f"{what}_in_obstacle",
                                  f"the footprint at {what} ({x:.3f}, {y:.3f}, yaw {yaw:.2f}) overlaps "
                                  f"a wall, an edge or a drop{self._nearest_hint(x, y)}")
            return [yaw]
        heading = math.atan2(toward[1] - y, toward[0] - x)
        bins = np.arange(m.params.yaw_bins)
        yaws = bins * self._bin_width
        ok = [float(a) for a in yaws if self.state_valid(x, y, a)]
        if not ok:
            raise PlanFailure(f"{what}_in_obstacle",
                              f"the footprint at {what} ({x:.3f}, {y:.3f}) overlaps a wall, an edge or "
                              f"a drop at every yaw{self._nearest_hint(x, y)}")
        # a yaw and its half turn are the same footprint: prefer facing the other end
        cand = []
        for a in ok:
            for c in (a, _wrap(a + math.pi)):
                cand.append((abs(_wrap(c - heading)), _wrap(c)))
        cand.sort()
        return [c for _, c in cand]

    def _nearest_hint(self, x: float, y: float) -> str:
        free = self.map.free_any_yaw()
        if not free.any():
            return ""
        j, i = self.map.cell(x, y)
        jj, ii = np.nonzero(free)
        k = int(np.argmin((jj - j) ** 2 + (ii - i) ** 2))
        cx, cy = self.map.centre(jj[k], ii[k])
        return f"; nearest free position ({float(cx):.2f}, {float(cy):.2f})"

    def _plan(self, start, goal, budget_s, t0) -> PlanResult:
        from ompl import base as ob, geometric as og

        if not (isinstance(budget_s, (int, float)) and math.isfinite(budget_s) and budget_s > 0):
            raise PlanFailure("bad_budget", f"budget_s must be a positive number of seconds, got {budget_s!r}")
        m = self.map
        start_yaws = self._check_end("start", start, goal[:2])
        goal_yaws = self._check_end("goal", goal, start[:2])
        sl = self.labels[m.cell(start[0], start[1])]
        gl = self.labels[m.cell(goal[0], goal[1])]
        if sl == 0 or gl == 0 or sl != gl:
            raise PlanFailure("unreachable", f"no free connection from start ({start[0]:.2f}, {start[1]:.2f}) "
                                             f"to goal ({goal[0]:.2f}, {goal[1]:.2f}) on the map "
                                             "(walls, drops or steps higher than "
                                             f"{m.params.robot.climb:.2f} m in between)")
        tm = {"checks": time.perf_counter() - t0}
        t_ref = time.perf_counter()
        ref = reference.shortest(m, start[:2], goal[:2], self.graph)
        ref_len = ref["smoothed_length"] if ref else 0.0
        tm["reference"] = time.perf_counter() - t_ref
        t_setup = time.perf_counter()

        space = ob.SE2StateSpace()
        bounds = ob.RealVectorBounds(2)
        xmin, xmax, ymin, ymax = m.extent
        bounds.setLow(0, xmin)
        bounds.setHigh(0, xmax)
        bounds.setLow(1, ymin)
        bounds.setHigh(1, ymax)
        space.setBounds(bounds)
        space.setSubspaceWeight(1, self.yaw_weight)
        si = ob.SpaceInformation(space)
        planner_self = self

        def valid(s) -> bool:
            return planner_self.state_valid(s.getX(), s.getY(), s.getYaw())

        class Motion(ob.MotionValidator):
            def checkMotion(self, s1, s2, *rest):
                if rest:  # the (s1, s2, lastValid) overload is not used by BIT* or the simplifier
                    return False
                return planner_self.motion_valid((s1.getX(), s1.getY(), s1.getYaw()),
                                                 (s2.getX(), s2.getY(), s2.getYaw()))

        si.setStateValidityChecker(valid)
        motion = Motion(si)
        si.setMotionValidator(motion)
        si.setup()

        s = space.allocState()
        s.setX(float(start[0]))
        s.setY(float(start[1]))
        s.setYaw(float(start_yaws[0]))
        pdef = ob.ProblemDefinition(si)
        pdef.addStartState(s)
        goals = ob.GoalStates(si)
        for yaw in goal_yaws[:4]:  # up to four free goal yaws, best-aligned first
            g = space.allocState()
            g.setX(float(goal[0]))
            g.setY(float(goal[1]))
            g.setYaw(float(yaw))
            goals.addState(g)
        pdef.setGoal(goals)
        obj = ob.PathLengthOptimizationObjective(si)
        pdef.setOptimizationObjective(obj)
        planner = og.BITstar(si)
        if self.samples_per_batch:
            planner.setSamplesPerBatch(self.samples_per_batch)
        planner.setProblemDefinition(pdef)
        planner.setup()

        # BIT* in slices: after each slice that has a solution, simplify a copy and keep the
        # shortest; stop once it is within good_enough of the planar reference or when the
        # budget is spent (BIT* keeps its graph between solve calls, so slicing loses nothing)
        simp = og.PathSimplifier(si, goals, obj)
        tm["setup"] = time.perf_counter() - t_setup
        deadline = t0 + budget_s
        best, best_len, solve_s, seen_cost = None, math.inf, 0.0, math.inf
        simplify_s = 0.0
        while True:
            left = deadline - time.perf_counter()
            if left <= 0:
                break
            t_solve = time.perf_counter()
            planner.solve(ob.timedPlannerTerminationCondition(min(self.slice_s, left)))
            solve_s += time.perf_counter() - t_solve
            if not pdef.hasExactSolution():
                continue
            raw = pdef.getSolutionPath()
            cost = raw.length()
            if cost >= seen_cost - 1e-9:
                continue  # nothing new since the last slice
            seen_cost = cost
            t_simp = time.perf_counter()
            cand = og.PathGeometric(raw)
            simp.simplify(cand, max(0.0, min(self.simplify_s, deadline - time.perf_counter())))
            simplify_s += time.perf_counter() - t_simp
            poses = [(st.getX(), st.getY(), st.getYaw()) for st in cand.getStates()]
            plen = sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(poses, poses[1:]))
            if plen < best_len:
                best, best_len = poses, plen
            # the reference joins cell centres: allow it two cells of discretisation
            if ref is not None and best_len <= self.good_enough * ref_len + 2 * m.resolution:
                break
        if best is None:
            raise PlanFailure("timeout", f"no path found within the budget of {budget_s:.3g} s")
        poses = best
        tm["solve"], tm["simplify"] = solve_s, simplify_s
        t_post = time.perf_counter()
        waypoints = self._face_travel(self._densify(poses), keep_goal_yaw=goal[2] is not None)
        # final check of what we hand out (the simplifier works through our validators, so
        # this never fails unless something is wrong with them)
        for a, b in zip(waypoints, waypoints[1:]):
            if not self.motion_valid((a.x, a.y, a.yaw), (b.x, b.y, b.yaw)):
                raise PlanFailure("internal", "the simplified path failed its final check")
        length = float(sum(math.hypot(b.x - a.x, b.y - a.y) for a, b in zip(waypoints, waypoints[1:])))
        tm["post"] = time.perf_counter() - t_post
        return PlanResult(ok=True, waypoints=waypoints, length=length, plan_s=time.perf_counter() - t0,
                          solve_s=solve_s, reference_length=ref_len, timings=tm)

    def _face_travel(self, wps: list[Waypoint], keep_goal_yaw: bool, max_rounds: int = 60) -> list[Waypoint]:
        """Choose the yaw of every inner waypoint so the robot faces its direction of travel
        as much as the footprint allows (a quadruped walks forward best and climbs stairs
        facing them); BIT* treats yaw as a free coordinate, so its yaws are often sideways.

        A shortest path over yaw candidates per waypoint (the travel heading and seven
        turns of it by multiples of 45 deg, the planner's yaw and its half turn), cost =
        misalignment with the heading + a little for turning, with lazy edge checks: the
        best assignment is computed ignoring motion validity, its motions are checked, the
        invalid ones are removed and it is computed again.  The planner's own yaws are
        always a valid assignment, so there is always an answer; after `max_rounds` that is
        the one returned."""
        n = len(wps)
        if n < 3:
            return wps
        last = n - 1
        cands: list[list[float]] = []
        heads: list[float] = []
        for k, w in enumerate(wps):
            prv, nxt = wps[max(k - 1, 0)], wps[min(k + 1, last)]
            dx, dy = nxt.x - prv.x, nxt.y - prv.y
            h = math.atan2(dy, dx) if math.hypot(dx, dy) > 1e-9 else w.yaw
            heads.append(h)
            if k == 0 or (k == last and keep_goal_yaw):
                cands.append([w.yaw])
                continue
            c = [w.yaw, _wrap(w.yaw + math.pi)] + [_wrap(h + j * math.pi / 4) for j in range(8)]
            cands.append([y for y in c if self.state_valid(w.x, w.y, y)])
        node_cost = [np.array([abs(_wrap(y - heads[k])) for y in cs]) for k, cs in enumerate(cands)]
        turn = 0.2
        known: dict[tuple[int, int, int], bool] = {}  # (k, a, b) -> motion k:a -> k+1:b valid
        invalid: list[list[tuple[int, int]]] = [[] for _ in range(last)]
        for _ in range(max_rounds):
            # Viterbi over the candidates, edges known invalid excluded
            cost = node_cost[0].copy()
            back: list[np.ndarray] = []
            for k in range(last):
                ya, yb = np.array(cands[k]), np.array(cands[k + 1])
                step = turn * np.abs((yb[None, :] - ya[:, None] + math.pi) % (2 * math.pi) - math.pi)
                total = cost[:, None] + step
                for a, b in invalid[k]:
                    total[a, b] = math.inf
                arg = np.argmin(total, axis=0)
                cost = total[arg, np.arange(len(yb))] + node_cost[k + 1]
                back.append(arg)
            if not np.isfinite(cost).any():
                break
            choice = [int(np.argmin(cost))]
            for k in range(last - 1, -1, -1):
                choice.append(int(back[k][choice[-1]]))
            choice.reverse()
            all_ok = True
            for k in range(last):
                key = (k, choice[k], choice[k + 1])
                if key not in known:
                    a, b = wps[k], wps[k + 1]
                    known[key] = self.motion_valid((a.x, a.y, cands[k][choice[k]]),
                                                   (b.x, b.y, cands[k + 1][choice[k + 1]]))
                    if not known[key]:
                        invalid[k].append((choice[k], choice[k + 1]))
                if not known[key]:
                    all_ok = False
            if all_ok:
                return [Waypoint(w.x, w.y, w.z, float(cands[k][choice[k]])) for k, w in enumerate(wps)]
        return wps

    def _densify(self, poses: list[tuple[float, float, float]]) -> list[Waypoint]:
        """Waypoints every <= spacing metres along the path (yaw interpolated the short way
        round), each with the surface height under it."""
        out: list[tuple[float, float, float]] = [poses[0]]
        for a, b in zip(poses, poses[1:]):
            d = math.hypot(b[0] - a[0], b[1] - a[1])
            n = max(1, int(math.ceil(d / self.spacing)))
            dyaw = _wrap(b[2] - a[2])
            for k in range(1, n + 1):
                t = k / n
                out.append((a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t, _wrap(a[2] + dyaw * t)))
        xs = np.array([p[0] for p in out])
        ys = np.array([p[1] for p in out])
        zs = self.map.surface(xs, ys)
        return [Waypoint(float(x), float(y), float(z), float(yaw)) for (x, y, yaw), z in zip(out, zs)]
