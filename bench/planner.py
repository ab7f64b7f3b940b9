"""Planner speed and path quality on the paper world: robot_start -> second_goal (across
the floor, up the staircase, along the mezzanine), over N runs (OMPL is randomised).

Prints per run and in total: plan time (the whole query: checks, components, reference
bound, BIT*, simplification, densification), the planar path length, and its ratio to the
shortest path on the SAME map computed in the same run.  The reference is the any-yaw
free space of the map (cells where the footprint fits at SOME yaw, a relaxation of the
SE(2) problem), searched two ways:

  * A*, 8-connected, numpy + heapq (reference.astar), then any-angle smoothing
    (line-of-sight string pulling over the A* cells);
  * Dijkstra, 16-connected, scipy (reference.GridGraph), then the same smoothing.

The shorter smoothed length of the two is the reference of the ratio (the raw 8-connected
A* length is printed too: it overestimates the Euclidean shortest path by up to ~8 %).

Every run plans from scratch (new OMPL space, problem and BIT* instance); the runs are
done twice: "cold" drops the planner's cached Dijkstra tree of the goal before each run
(a goal never asked for before), "warm" keeps it (a service asked for the same goal again).

Targets (issue 7), judged on the cold runs: plan time p50 < 0.5 s, length within 10 % of
the reference, a path in every run.

    overseer bench planner                 # 20 runs, budget 1 s
    overseer bench planner --runs 50 --budget 0.5
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from services.planner import reference  # noqa: E402
from services.planner.heightmap import WorldSpec, build, load_or_build  # noqa: E402
from services.planner.ompl_planner import Planner  # noqa: E402
from services.planner.quiet import silence_leak_report  # noqa: E402
from services.planner.service import STATIC_GROUP, world_for_cell  # noqa: E402

TARGET_P50_S = 0.5
TARGET_RATIO = 1.10


def percentile(values, q):
    v = sorted(values)
    k = max(0, min(len(v) - 1, int(round(q / 100 * (len(v) - 1)))))
    return v[k]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="overseer bench planner", description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--budget", type=float, default=1.0, help="budget_s per plan (default: %(default)s)")
    ap.add_argument("--world", default=None, help="world file (default: models/worlds/paper.xml)")
    ap.add_argument("--start", default="robot_start")
    ap.add_argument("--goal", default="second_goal")
    args = ap.parse_args(argv)
    silence_leak_report()
    from ompl import util as ou
    ou.setLogLevel(ou.LOG_WARN)

    spec = world_for_cell("paper") if args.world is None else WorldSpec(Path(args.world), STATIC_GROUP)
    t0 = time.perf_counter()
    tmap = build(spec)
    t_build = time.perf_counter() - t0
    load_or_build(spec)  # make sure the cache holds it
    t0 = time.perf_counter()
    tmap = load_or_build(spec)
    t_load = time.perf_counter() - t0
    ny, nx = tmap.shape
    print(f"world {spec.path.name}: map {nx}x{ny} cells of {tmap.resolution} m, "
          f"{tmap.params.yaw_bins} yaw bins; built in {t_build:.2f} s, loaded from cache in {t_load * 1e3:.0f} ms")

    s = tmap.sites[args.start]
    g = tmap.sites[args.goal]
    start, goal = (s[0], s[1], s[3]), (g[0], g[1], g[3])
    t0 = time.perf_counter()
    planner = Planner(tmap)
    t_setup = time.perf_counter() - t0

    t0 = time.perf_counter()
    ref_astar = reference.shortest(tmap, start[:2], goal[:2])
    t_astar = time.perf_counter() - t0
    t0 = time.perf_counter()
    ref_dij = reference.shortest(tmap, start[:2], goal[:2], planner.graph)
    t_dij = time.perf_counter() - t0
    if ref_astar is None or ref_dij is None:
        print(f"no reference path from {args.start} to {args.goal}: the goal is unreachable on this map")
        return 1
    ref_len = min(ref_astar["smoothed_length"], ref_dij["smoothed_length"])
    print(f"reference (any-yaw free space, {args.start} -> {args.goal}):")
    print(f"  A* 8-connected (heapq):      grid {ref_astar['grid_length']:.3f} m, any-angle smoothed "
          f"{ref_astar['smoothed_length']:.3f} m  ({t_astar * 1e3:.0f} ms)")
    print(f"  Dijkstra 16-connected (scipy): grid {ref_dij['grid_length']:.3f} m, any-angle smoothed "
          f"{ref_dij['smoothed_length']:.3f} m  ({t_dij * 1e3:.0f} ms)")
    print(f"  reference length = {ref_len:.3f} m (the shorter smoothed one); planner setup {t_setup * 1e3:.0f} ms")

    results = {}
    for mode in ("cold", "warm"):
        # cold: the planner's per-goal Dijkstra tree is dropped before every run (a new
        # goal); warm: kept, as in a service asked for the same goal again
        print(f"\n{mode}: {args.runs} runs, budget {args.budget} s")
        print(f"{'run':>3} {'ok':>3} {'plan s':>7} {'cpu s':>6} {'solve s':>7} {'length m':>9} {'ratio':>6} "
              f"{'waypoints':>9}")
        times, ratios, fails, phases, cpus = [], [], 0, [], []
        for k in range(args.runs):
            if mode == "cold":
                planner.graph.forget()
            c0 = time.process_time()
            r = planner.plan(start, goal, args.budget)
            cpu = time.process_time() - c0
            times.append(r.plan_s)
            cpus.append(cpu)
            if r.ok:
                phases.append(r.timings)
                ratios.append(r.length / ref_len)
                print(f"{k + 1:3d} {'yes':>3} {r.plan_s:7.3f} {cpu:6.3f} {r.solve_s:7.3f} {r.length:9.3f} "
                      f"{r.length / ref_len:6.3f} {len(r.waypoints):9d}", flush=True)
            else:
                fails += 1
                print(f"{k + 1:3d} {'no':>3} {r.plan_s:7.3f} {cpu:6.3f} {r.solve_s:7.3f}   {r.reason}", flush=True)
        results[mode] = (times, ratios, fails, phases, cpus)

    print()
    for mode, (times, ratios, fails, phases, cpus) in results.items():
        print(f"{mode}: plan time p50 {statistics.median(times):.3f} s, p90 {percentile(times, 90):.3f} s, "
              f"max {max(times):.3f} s (CPU time p50 {statistics.median(cpus):.3f} s); ", end="")
        if ratios:
            print(f"length / reference median {statistics.median(ratios):.3f}, max {max(ratios):.3f}; "
                  f"{fails} of {args.runs} without a path")
            print("  median per phase: " + ", ".join(
                f"{k} {statistics.median(p.get(k, 0.0) for p in phases) * 1e3:.0f} ms"
                for k in ("checks", "reference", "setup", "solve", "simplify", "post")))
        else:
            print(f"no path in {args.runs} runs")
    print(f"targets (judged on the cold runs): p50 < {TARGET_P50_S} s, length <= {TARGET_RATIO:.2f} x reference, "
          "no run without a path")
    times, ratios, fails, _, _ = results["cold"]
    p50 = statistics.median(times)
    try:
        load = os.getloadavg()[0]
        print(f"machine: {os.cpu_count()} cores, load average {load:.1f} during the run"
              + (" (loaded: times are inflated)" if load > (os.cpu_count() or 1) else ""))
    except OSError:
        pass
    ok = fails == 0 and p50 < TARGET_P50_S and ratios and max(ratios) <= TARGET_RATIO
    print("targets met" if ok else "TARGETS MISSED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
