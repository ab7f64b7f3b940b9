"""The planner: traversability map, OMPL paths across floors, failure reasons, the service
over a real Zenoh router, the CLIs.  Real MuJoCo, real OMPL, real router; the paper world
(models/worlds/paper.xml) and a small fixture world (tests/fixtures/planner_world.xml)."""

from __future__ import annotations

import math
import shutil
import subprocess
import sys
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from services.common import keys
from services.common.protocol.planner import PLAN_CODES, PlanReply, PlanRequest, Pose2
from services.common.wire import WireError
from services.planner import reference
from services.planner.heightmap import MapParams, WorldSpec, load_or_build, world_hash
from services.planner.ompl_planner import REASONS, Planner
from services.planner.quiet import silence_leak_report
from services.planner.service import PlannerService, answer, world_for_cell

silence_leak_report()  # OMPL's nanobind leak report at exit is noise, not a test result

REPO = Path(__file__).resolve().parent.parent
FIXTURE = REPO / "tests" / "fixtures" / "planner_world.xml"
PAPER = world_for_cell("paper")
# generous: the planner stops as soon as its path is within 5 % of the map's lower bound
# (typically 0.1-0.3 s); the budget only matters on a loaded machine
BUDGET = 5.0


@pytest.fixture(scope="module", autouse=True)
def _quiet_ompl():
    from ompl import util as ou
    ou.setLogLevel(ou.LOG_WARN)


@pytest.fixture(scope="module")
def paper():
    tmap = load_or_build(PAPER)
    return tmap, Planner(tmap)


@pytest.fixture(scope="module")
def fixture_world():
    tmap = load_or_build(WorldSpec(FIXTURE, 0))
    return tmap, Planner(tmap)


class PaperBuilding:
    """Where things are in the paper world, read from its named geoms (so these tests
    follow the world file when it moves a wall): each box as (lo, hi) world corners."""

    def __init__(self):
        import mujoco
        model = mujoco.MjModel.from_xml_path(str(PAPER.path))
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        self.box = {}
        for g in range(model.ngeom):
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g)
            if name and model.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
                r = np.abs(data.geom_xmat[g].reshape(3, 3)) @ model.geom_size[g]
                self.box[name] = (data.geom_xpos[g] - r, data.geom_xpos[g] + r)
        steps = [self.box[f"floor_step_{k}"] for k in range(1, 6)]
        self.stairs_lo = np.min([lo for lo, _ in steps], axis=0)
        self.stairs_hi = np.max([hi for _, hi in steps], axis=0)
        self.rise = float(steps[0][1][2])
        self.mezzanine_z = float(self.box["floor_mezzanine"][1][2])

    def centre(self, *names):
        """Centre of the first box with one of these names (or name prefixes: the stair
        side walls are one box or one per tread, depending on the world's version)."""
        for name in names:
            for key in sorted(self.box):
                if key == name or key.startswith(name):
                    lo, hi = self.box[key]
                    return (lo + hi) / 2
        raise KeyError(f"no box named {names} in {PAPER.path.name}")


BUILDING = PaperBuilding()


def site(tmap, name):
    x, y, _z, _yaw = tmap.sites[name]
    return (x, y, None)


# --- independent check of a path against the MuJoCo geometry (not the map) --------------
class GeometryCheck:
    """Casts rays with mj_ray at points of the robot's footprint, straight from the world's
    static geoms, to judge a pose without using the planner's map."""

    def __init__(self, world: WorldSpec):
        import mujoco
        self.mj = mujoco
        self.model = mujoco.MjModel.from_xml_path(str(world.path))
        self.data = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, self.data)
        self.mask = np.zeros(6, np.uint8)
        self.mask[world.static_group] = 1

    def surface(self, x, y):
        gid = np.zeros(1, np.int32)
        d = self.mj.mj_ray(self.model, self.data, np.array([x, y, 10.0]), np.array([0, 0, -1.0]),
                           self.mask, 1, -1, gid)
        name = self.mj.mj_id2name(self.model, self.mj.mjtObj.mjOBJ_GEOM, int(gid[0])) if d >= 0 else None
        return (10.0 - d if d >= 0 else math.nan), name

    def footprint(self, x, y, yaw, length=0.65, width=0.30, nu=9, nv=5):
        """Heights and geom names on an nu x nv grid over the footprint (~8 cm apart)."""
        c, s = math.cos(yaw), math.sin(yaw)
        zs = np.zeros((nu, nv))
        names = []
        for a, u in enumerate(np.linspace(-length / 2, length / 2, nu)):
            for b, v in enumerate(np.linspace(-width / 2, width / 2, nv)):
                zs[a, b], n = self.surface(x + c * u - s * v, y + s * u + c * v)
                names.append(n)
        return zs, names


@pytest.fixture(scope="module")
def paper_geometry():
    return GeometryCheck(PAPER)


def assert_path_sound(tmap, planner, reply_or_result, geometry=None, walkable_prefix=None):
    wps = reply_or_result.waypoints
    assert len(wps) >= 2
    climb = tmap.params.robot.climb
    for w in wps:
        assert planner.state_valid(w.x, w.y, w.yaw), f"waypoint footprint not free: {w}"
        assert abs(w.z - float(tmap.surface(w.x, w.y))) < 1e-6
    for a, b in zip(wps, wps[1:]):
        assert math.hypot(b.x - a.x, b.y - a.y) <= planner.spacing + 1e-6
        assert planner.motion_valid((a.x, a.y, a.yaw), (b.x, b.y, b.yaw)), f"segment invalid: {a} -> {b}"
        assert abs(b.z - a.z) <= climb + 1e-6
    if geometry is not None:
        for w in wps:
            zs, names = geometry.footprint(w.x, w.y, w.yaw)
            assert np.isfinite(zs).all(), f"part of the footprint at {w} is off the surface"
            # neighbouring samples (<= 8 cm apart) never differ by more than one step: no wall
            # and no drop under the robot
            assert np.abs(np.diff(zs, axis=0)).max() <= climb and np.abs(np.diff(zs, axis=1)).max() <= climb, \
                f"a wall or a drop under the footprint at {w}: {np.round(zs, 2)}"
            if walkable_prefix:
                assert all(n and n.startswith(walkable_prefix) for n in names), \
                    f"the footprint at {w} stands on a non-walkable geom: {set(names)}"


# --- the map -----------------------------------------------------------------------------
def test_map_sees_only_the_static_group(fixture_world):
    tmap, _ = fixture_world
    # a robot-sized body (group 2) and a box (group 1) stand in the fixture: not in the map
    assert float(tmap.surface(2.0, 1.5)) == 0.0
    assert float(tmap.surface(3.0, 4.0)) == 0.0
    # the mezzanine, a stair tread, the belt and a wall are
    assert float(tmap.surface(3.0, 8.7)) == pytest.approx(0.66, abs=1e-6)
    assert float(tmap.surface(9.0, 5.74)) == pytest.approx(0.22, abs=1e-6)
    assert float(tmap.surface(0.35, 4.0)) == pytest.approx(0.45, abs=1e-6)
    assert float(tmap.surface(5.0, 1.05)) == pytest.approx(1.0, abs=1e-6)


def test_slope_limit(fixture_world):
    tmap, _ = fixture_world
    limit = tmap.params.robot.max_slope_deg
    gentle, steep = tmap.cell(6.6, 3.9), tmap.cell(7.4, 3.9)   # ramps of 20 and 45 deg
    assert tmap.slope_deg[gentle] == pytest.approx(20.0, abs=1.0) and tmap.step[gentle] == 0.0
    assert tmap.slope_deg[steep] == pytest.approx(45.0, abs=1.0) and tmap.step[steep] == 0.0
    assert tmap.slope_deg[gentle] <= limit < tmap.slope_deg[steep]
    assert tmap.terrain_ok[gentle] and not tmap.terrain_ok[steep]


def test_stairs_are_steps_and_walls_are_not(paper):
    tmap, _ = paper
    rb, b = tmap.params.robot, BUILDING
    # the staircase centre line from the first floor up to the mezzanine
    xc = 0.5 * (b.stairs_lo[0] + b.stairs_hi[0])
    ys = np.arange(b.stairs_lo[1] - 0.4, b.stairs_hi[1] + 0.4, tmap.resolution / 2)
    z = tmap.surface(np.full_like(ys, xc), ys)
    assert np.all(np.diff(z) >= -1e-9), "the staircase profile must only rise"
    levels = np.unique(np.round(z, 3))
    assert list(levels) == pytest.approx([k * b.rise for k in range(7)], abs=1e-3)
    assert levels[-1] == pytest.approx(b.mezzanine_z, abs=1e-3)
    assert np.abs(np.diff(z)).max() <= rb.climb
    # every cell along the stairs can be stood on; the stair side wall cannot
    j, i = tmap.cell(np.full_like(ys, xc), ys)
    assert tmap.terrain_ok[j, i].all()
    wx, wy, _ = b.centre("wall_stairs_west", "rail_stairs_west")
    assert not tmap.terrain_ok[tmap.cell(wx, wy)] and tmap.step[tmap.cell(wx, wy)] > rb.climb
    # the mezzanine edge (a drop behind the railing) is blocked, its deck is free
    lo, hi = b.box["floor_mezzanine"]
    rx = b.centre("rail_mezzanine_south")[0]
    assert not tmap.terrain_ok[tmap.cell(rx, lo[1] + 0.01)]
    assert tmap.free_any_yaw()[tmap.cell(*tmap.sites["second_goal"][:2])]
    # the belt is an obstacle, and no footprint fits where the box is spawned
    bx, by, _ = b.centre("belt_bed")
    assert not tmap.free_any_yaw()[tmap.cell(bx, by)]
    # its flat frame top is not a floor_* geom: not walkable, although flat and low
    assert float(tmap.surface(bx, by)) == pytest.approx(b.box["belt_bed"][1][2], abs=1e-6)
    assert tmap.slope_deg[tmap.cell(bx, by)] == 0.0 and not tmap.terrain_ok[tmap.cell(bx, by)]
    # ... as are the wall tops
    assert not tmap.terrain_ok[tmap.cell(*b.centre("wall_south")[:2])]


def test_footprint_grid_depends_on_yaw(paper):
    tmap, planner = paper
    # docked: the robot's side at the belt's end, heading -y; facing the belt it would hit it
    x, y, _z, yaw = tmap.sites["dock"]
    assert planner.state_valid(x, y, yaw)
    assert not planner.state_valid(x, y, 0.0)


def test_map_cache_is_keyed_by_the_world_file(tmp_path, monkeypatch):
    monkeypatch.setenv("OVERSEER_CACHE", str(tmp_path / "cache"))
    world = tmp_path / "w.xml"
    shutil.copy(FIXTURE, world)
    spec = WorldSpec(world, 0)
    first = load_or_build(spec)
    files = list((tmp_path / "cache" / "planner").glob("map-*.npz"))
    assert len(files) == 1
    stamp = files[0].stat()
    second = load_or_build(spec)
    again = files[0].stat()  # read from the cache, not built and written again
    assert (again.st_ino, again.st_mtime_ns) == (stamp.st_ino, stamp.st_mtime_ns)
    assert (second.free == first.free).all() and np.array_equal(second.height, first.height, equal_nan=True)
    assert second.sites == first.sites
    # a changed world is a different map (the first tread raised by 5 cm)
    world.write_text(world.read_text().replace('pos="8.975 5.38 0.055" size="0.975 0.18 0.055"',
                                               'pos="8.975 5.38 0.080" size="0.975 0.18 0.080"'))
    assert world_hash(world, MapParams(), 0) != first.world_hash
    third = load_or_build(spec)
    assert float(third.surface(9.0, 5.38)) == pytest.approx(0.16, abs=1e-6)
    assert len(list((tmp_path / "cache" / "planner").glob("map-*.npz"))) == 2
    # an included file is part of the key too
    extra = tmp_path / "extra.xml"
    extra.write_text('<mujoco><worldbody><geom name="block" type="box" pos="3 3 0.05" size="0.2 0.2 0.05"/>'
                     '</worldbody></mujoco>')
    world.write_text(world.read_text().replace("<worldbody>", '<include file="extra.xml"/>\n  <worldbody>', 1))
    with_block = load_or_build(spec)
    assert float(with_block.surface(3.0, 3.0)) == pytest.approx(0.10, abs=1e-6)
    extra.write_text(extra.read_text().replace('pos="3 3 0.05" size="0.2 0.2 0.05"', 'pos="3 3 0.1" size="0.2 0.2 0.1"'))
    taller = load_or_build(spec)
    assert taller.world_hash != with_block.world_hash
    assert float(taller.surface(3.0, 3.0)) == pytest.approx(0.20, abs=1e-6)


# --- paths -------------------------------------------------------------------------------
def test_start_to_first_goal(paper, paper_geometry):
    tmap, planner = paper
    res = planner.plan(site(tmap, "robot_start"), site(tmap, "first_goal"), BUDGET)
    assert res.ok, res.reason
    w0, wn = res.waypoints[0], res.waypoints[-1]
    assert (w0.x, w0.y) == pytest.approx(tmap.sites["robot_start"][:2])
    assert (wn.x, wn.y) == pytest.approx(tmap.sites["first_goal"][:2])
    assert all(w.z == 0.0 for w in res.waypoints)
    assert_path_sound(tmap, planner, res, paper_geometry, walkable_prefix="floor_")


def test_first_goal_to_second_floor_through_the_stairs(paper, paper_geometry):
    tmap, planner = paper
    res = planner.plan(site(tmap, "first_goal"), site(tmap, "second_goal"), BUDGET)
    assert res.ok, res.reason
    b = BUILDING
    zs = np.array([w.z for w in res.waypoints])
    assert zs[0] == 0.0 and zs[-1] == pytest.approx(b.mezzanine_z, abs=1e-6)
    assert np.all(np.diff(zs) >= -1e-9), "going up one staircase, the path never descends"
    climbing = [w for w in res.waypoints if 0.0 < w.z < b.mezzanine_z - 1e-6]
    # several waypoints on intermediate treads, all inside the staircase
    assert len({round(w.z, 2) for w in climbing}) >= 3, sorted({round(w.z, 2) for w in climbing})
    for w in climbing:
        assert b.stairs_lo[0] <= w.x <= b.stairs_hi[0] and b.stairs_lo[1] - 0.1 <= w.y <= b.stairs_hi[1] + 0.1, \
            f"off the staircase at intermediate height: {w}"
        # the robot climbs facing up the stairs (+y), not sideways: on the middle treads
        # within 0.5 rad; on the first and the last tread, where the path may enter or leave
        # diagonally (it faces its direction of travel), within 1 rad
        off = abs(math.remainder(w.yaw - math.pi / 2, 2 * math.pi))
        assert off < (0.5 if 0.2 < w.z < 0.5 else 1.0), f"not facing up the stairs: {w}"
    # and it walks forward: inner waypoints face their direction of travel
    wps = res.waypoints
    backwards = [b for a, b, c in zip(wps, wps[1:], wps[2:])
                 if abs(math.remainder(b.yaw - math.atan2(c.y - a.y, c.x - a.x), 2 * math.pi)) > math.pi / 2]
    assert len(backwards) <= 2, backwards
    assert_path_sound(tmap, planner, res, paper_geometry, walkable_prefix="floor_")


def test_path_length_close_to_the_grid_reference(paper):
    tmap, planner = paper
    s, g = site(tmap, "robot_start"), site(tmap, "second_goal")
    res = planner.plan(s, g, BUDGET)
    assert res.ok, res.reason
    graph = reference.GridGraph(tmap)
    fast = reference.shortest(tmap, s[:2], g[:2], graph)       # 16-connected Dijkstra
    slow = reference.shortest(tmap, s[:2], g[:2])              # 8-connected heapq A*
    assert slow["grid_length"] >= fast["grid_length"] - 1e-9   # 8-connected is never shorter
    assert abs(fast["smoothed_length"] - slow["smoothed_length"]) < 0.03 * slow["smoothed_length"]
    assert res.length <= 1.10 * fast["smoothed_length"], (res.length, fast)
    assert res.length >= 0.97 * fast["smoothed_length"], "shorter than the any-yaw relaxation: bad check"


def test_fixture_world_path_over_the_stairs(fixture_world):
    tmap, planner = fixture_world
    res = planner.plan(site(tmap, "robot_start"), site(tmap, "second_goal"), BUDGET)
    assert res.ok, res.reason
    assert res.waypoints[-1].z == pytest.approx(0.66)
    assert len({round(w.z, 2) for w in res.waypoints}) >= 5
    assert_path_sound(tmap, planner, res)


# --- failures with reasons ---------------------------------------------------------------
def test_unreachable_enclosed_spot(fixture_world):
    tmap, planner = fixture_world
    res = planner.plan(site(tmap, "robot_start"), site(tmap, "enclosed"), 1.0)
    assert not res.ok and res.code == "unreachable"
    assert res.reason.startswith("unreachable: ") and "(5.00, 2.00)" in res.reason
    assert res.plan_s < 0.5  # answered from the map's components, not by burning the budget


def _inside(*names):
    x, y, _ = BUILDING.centre(*names)
    return (float(x), float(y), None)


def test_without_the_stairs_the_second_floor_is_unreachable(tmp_path, monkeypatch):
    """The same fixture world with its steps removed: the mezzanine face (0.66 m) is a wall,
    not a step, so the second floor can no longer be reached."""
    monkeypatch.setenv("OVERSEER_CACHE", str(tmp_path / "cache"))
    world = tmp_path / "no_stairs.xml"
    text = "\n".join(line for line in FIXTURE.read_text().splitlines() if 'name="step' not in line)
    world.write_text(text)
    tmap = load_or_build(WorldSpec(world, 0))
    planner = Planner(tmap)
    res = planner.plan(site(tmap, "robot_start"), site(tmap, "second_goal"), BUDGET)
    assert not res.ok and res.code == "unreachable", res.reason
    assert planner.plan(site(tmap, "robot_start"), site(tmap, "first_goal"), BUDGET).ok


@pytest.mark.parametrize("goal,code", [
    (_inside("belt_bed"), "goal_in_obstacle"),           # on the conveyor
    (_inside("wall_east"), "goal_in_obstacle"),          # inside the east wall
    (_inside("wall_stairs_west", "rail_stairs_west"), "goal_in_obstacle"),  # in the stair side wall
    ((20.0, 0.0, None), "goal_outside_map"),
    ((0.0, -7.0, None), "goal_outside_map"),
])
def test_invalid_goals(paper, goal, code):
    tmap, planner = paper
    res = planner.plan(site(tmap, "robot_start"), goal, 1.0)
    assert not res.ok and res.code == code, res.reason
    assert res.reason.startswith(code + ": ")


def test_invalid_starts(paper):
    tmap, planner = paper
    g = site(tmap, "second_goal")
    res = planner.plan((30.0, 1.0, None), g, 1.0)
    assert res.code == "start_outside_map"
    x, y, _z, _yaw = tmap.sites["dock"]
    res = planner.plan((x, y, 0.0), g, 1.0)   # docked but facing the belt: overlaps it
    assert res.code == "start_in_obstacle" and "nearest free position" in res.reason
    res = planner.plan((x, y, None), g, BUDGET)  # any yaw: the docking heading fits
    assert res.ok, res.reason


def test_start_tolerance_gets_a_drifted_robot_off_the_belt(paper):
    tmap, planner = paper
    x, y, _z, yaw = tmap.sites["dock"]
    belt_side = math.copysign(1.0, BUILDING.centre("belt_bed")[0] - x)
    drifted = (x + 0.05 * belt_side, y, yaw + 0.06)  # 5 cm toward the belt, 3.4 deg turned
    g = site(tmap, "second_goal")
    assert planner.plan(drifted, g, BUDGET).code == "start_in_obstacle"
    res = planner.plan(drifted, g, BUDGET, start_tolerance=0.2)
    assert res.ok, res.reason
    w0, w1 = res.waypoints[0], res.waypoints[1]
    assert (w0.x, w0.y, w0.yaw) == pytest.approx(drifted)
    assert 0.0 < res.start_offset <= 0.2 and res.start_offset == pytest.approx(math.hypot(w1.x - w0.x, w1.y - w0.y))
    # from the free pose on, the path is sound
    rest = type(res)(ok=True, waypoints=res.waypoints[1:])
    assert_path_sound(tmap, planner, rest)
    # too far in to get out within the tolerance: still refused, with the reason
    deep = (float(BUILDING.centre("belt_bed")[0]), y, yaw)
    res = planner.plan(deep, g, BUDGET, start_tolerance=0.2)
    assert res.code == "start_in_obstacle" and "no free pose is within 0.20 m" in res.reason


@pytest.mark.parametrize("budget", [0.0, -1.0, float("nan")])
def test_bad_budget(paper, budget):
    tmap, planner = paper
    res = planner.plan(site(tmap, "robot_start"), site(tmap, "first_goal"), budget)
    assert not res.ok and res.code == "bad_budget"


def test_timeout(paper):
    tmap, planner = paper
    res = planner.plan(site(tmap, "robot_start"), site(tmap, "second_goal"), 1e-4)
    assert not res.ok and res.code == "timeout" and "budget" in res.reason


def test_failure_codes_are_documented():
    assert set(REASONS) <= set(PLAN_CODES)


# --- messages ----------------------------------------------------------------------------
def test_request_schema_reasons():
    with pytest.raises(WireError, match="goal"):
        PlanRequest.decode(msgpack.packb({"start": "robot_start"}))
    with pytest.raises(WireError, match="budget_s"):
        PlanRequest.decode(PlanRequest(start="a", goal="b").model_copy(update={"budget_s": 99.0}).encode())
    with pytest.raises(WireError, match="start"):
        PlanRequest.decode(msgpack.packb({"start": {"x": 1.0}, "goal": "b"}))
    with pytest.raises(WireError, match="start_tolerance"):
        PlanRequest.decode(msgpack.packb({"start": "a", "goal": "b", "start_tolerance": 2.0}))
    with pytest.raises(WireError, match="not msgpack|msgpack map"):
        PlanRequest.decode(b"\xc1\xc1")
    r = PlanRequest.decode(PlanRequest(start=Pose2(x=1, y=2), goal="second_goal", budget_s=0.5).encode())
    assert r.start == Pose2(x=1, y=2) and r.goal == "second_goal"
    assert PlanRequest.KEY == PlanReply.KEY == "overseer/{cell}/planner/plan"


def test_answer_by_site_names(paper):
    tmap, planner = paper
    reply = answer(planner, PlanRequest(start="robot_start", goal="first_goal"))
    assert reply.ok and reply.waypoints[-1].yaw == pytest.approx(tmap.sites["first_goal"][3], abs=1e-6)
    reply = answer(planner, PlanRequest(start="robot_start", goal="nowhere"))
    assert not reply.ok and reply.code == "unknown_site" and "second_goal" in reply.reason


_coord = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False) | st.sampled_from([-5.3, 0.0, 5.29, 1e-300])
_end = st.one_of(st.sampled_from(["robot_start", "second_goal", "dock", "", "x" * 200]),
                 st.builds(Pose2, x=_coord, y=_coord,
                           yaw=st.none() | st.floats(min_value=-1e3, max_value=1e3, allow_nan=False)))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(start=_end, goal=_end, budget=st.floats(min_value=-1.0, max_value=0.05, allow_nan=False))
def test_any_request_gets_a_reply(paper, start, goal, budget):
    """Whatever valid-schema request comes in, `answer` returns a reply, never raises; a
    path it returns is sound."""
    tmap, planner = paper
    reply = answer(planner, PlanRequest(start=start, goal=goal, budget_s=budget))
    assert isinstance(reply, PlanReply)
    if reply.ok:
        assert_path_sound(tmap, planner, reply)
    else:
        assert reply.code in PLAN_CODES and reply.reason.startswith(reply.code + ": ")
    PlanReply.decode(reply.encode())  # and it fits on the wire


# --- the service over a real router --------------------------------------------------------
def _ask(session, cell, payload, timeout=10.0) -> PlanReply:
    for reply in session.get(keys.planner_plan(cell), payload=payload, timeout=timeout):
        assert reply.ok is not None, reply.err.payload.to_bytes()
        return PlanReply.decode(reply.ok.payload)
    raise AssertionError("no reply")


def test_service_answers_over_the_bus(router, paper):
    tmap, planner = paper
    with router.session() as s_service, router.session() as s_client:
        service = PlannerService(s_service, "t1", planner)
        service.start()
        try:
            deadline = time.monotonic() + 5
            while not list(s_client.liveliness().get(keys.alive("t1", "planner"), timeout=1.0)):
                assert time.monotonic() < deadline, "no liveliness token alive/planner"
            good = _ask(s_client, "t1", PlanRequest(start="first_goal", goal="second_goal", budget_s=BUDGET).encode())
            assert good.ok and good.waypoints[-1].z == pytest.approx(BUILDING.mezzanine_z) and good.length > 5
            bad = _ask(s_client, "t1", b"\x00\x01garbage")
            assert not bad.ok and bad.code == "bad_request" and "msgpack" in bad.reason
            bad = _ask(s_client, "t1", msgpack.packb({"start": "robot_start", "goal": [1, 2]}))
            assert not bad.ok and bad.code == "bad_request" and "goal" in bad.reason
            empty = _ask(s_client, "t1", None)
            assert not empty.ok and empty.code == "bad_request"
            wx, wy, _ = _inside("wall_east")
            wall = _ask(s_client, "t1", PlanRequest(start="robot_start", goal=Pose2(x=wx, y=wy)).encode())
            assert wall.code == "goal_in_obstacle"
            zero = _ask(s_client, "t1", PlanRequest(start="robot_start", goal="first_goal", budget_s=0).encode())
            assert zero.code == "bad_budget"
            # still serving after all that; the client helper gets the same answers
            from services.planner.client import PlannerClient, PlannerUnreachable
            client = PlannerClient(s_client, "t1")
            fx, fy = tmap.sites["first_goal"][:2]
            again = client.plan("robot_start", Pose2(x=fx, y=fy), budget_s=BUDGET)
            assert again.ok and again.waypoints[-1].y == pytest.approx(fy)
            assert client.plan("robot_start", "nowhere").code == "unknown_site"
            with pytest.raises(PlannerUnreachable, match="no reply"):
                PlannerClient(s_client, "no-such-cell").plan_raw(b"", timeout=0.5)
        finally:
            service.stop()


# --- the command lines ---------------------------------------------------------------------
def test_plan_cli_prints_and_draws(tmp_path, capsys):
    from services.cli import main
    png = tmp_path / "plan.png"
    hx, hy, hz, _ = load_or_build(PAPER).sites["stairs_head"]
    assert main(["plan", "--from", "robot_start", "--to", f"{hx},{hy}", "--png", str(png)]) == 0
    out = capsys.readouterr().out
    assert out.startswith("path: ")
    rows = [line.split() for line in out.splitlines()[2:]]
    assert float(rows[-1][2]) == pytest.approx(hz, abs=2e-3)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    assert main(["plan", "--from", "robot_start", "--to", "20,0"]) == 3
    assert "goal_outside_map" in capsys.readouterr().out


def test_planner_cli_serves_until_terminated(router, capsys):
    proc = subprocess.Popen([sys.executable, "-m", "services.cli", "planner", "--cell", "t2",
                             "--world", str(PAPER.path), "--connect", router.endpoint],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        with router.session() as s:
            deadline = time.monotonic() + 30
            while not list(s.liveliness().get(keys.alive("t2", "planner"), timeout=1.0)):
                assert proc.poll() is None, proc.stderr.read()
                assert time.monotonic() < deadline, "the planner service did not come up"
                time.sleep(0.1)
            reply = _ask(s, "t2", PlanRequest(start="robot_start", goal="second_goal", budget_s=BUDGET).encode())
            assert reply.ok, reply.reason
            # `overseer plan --bus` asks this service instead of planning locally
            from services.cli import main
            assert main(["plan", "--bus", "--cell", "t2", "--connect", router.endpoint,
                         "--from", "robot_start", "--to", "first_goal", "--json"]) == 0
            out = capsys.readouterr()
            assert "planner map" not in out.err  # no local map was loaded
            bus_reply = PlanReply.model_validate_json(out.out)
            assert bus_reply.ok and bus_reply.waypoints[-1].x == pytest.approx(load_or_build(PAPER).sites["first_goal"][0])
    finally:
        proc.terminate()
        rc = proc.wait(timeout=20)
        err = proc.stderr.read()
        proc.stdout.close()
        proc.stderr.close()
    assert rc == 0, err
    assert "serving overseer/t2/planner/plan" in err and "leaked" not in err
