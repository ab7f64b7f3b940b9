"""A traversability map of a MuJoCo world: a 2.5-D height map from ray casting, the step
height and slope of every cell, and per yaw bin where the robot's footprint fits.

Why this shape: the planner (ompl_planner.py) needs a validity test for an SE(2) pose that
costs one array lookup, so the footprint check is precomputed once per world as a
footprint-dilated obstacle grid per yaw bin, and the result is cached on disk per hash of
the world file (and every file it includes) and of the map parameters.

The height map sees only the world's static building geoms (one geom group, see
WorldSpec.static_group), never the robot or the box.  It is 2.5-D: one surface height per
(x, y) cell, the highest one seen from above, so a floor under a slab is not represented.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from scipy import ndimage

MAP_FORMAT = 5  # bump when the map's meaning or the cache layout changes


@dataclass(frozen=True)
class RobotSpec:
    """The footprint and climbing ability the map is built for (an Aliengo-size quadruped)."""

    length: float = 0.65       # m, along the body x axis, incl. legs
    width: float = 0.30        # m, incl. legs
    margin: float = 0.03       # m of clearance added on every side of the footprint
    climb: float = 0.13        # m, highest step the robot can climb (stairs rise 0.10-0.12 m)
    max_slope_deg: float = 35.0


@dataclass(frozen=True)
class MapParams:
    """Grid and classification parameters; part of the cache key."""

    resolution: float = 0.04   # m per cell
    yaw_bins: int = 32         # bins over [0, pi) (the footprint is symmetric under a half turn)
    border: float = 0.2        # m added around the static geoms' extent
    # a height difference between neighbouring cells above this counts as a step (a
    # discontinuity), below it as slope: tan(60 deg) * resolution by default
    step_detect: float | None = None
    robot: RobotSpec = field(default_factory=RobotSpec)

    def step_threshold(self) -> float:
        return self.step_detect if self.step_detect is not None else float(np.tan(np.radians(60.0)) * self.resolution)


@dataclass(frozen=True)
class WorldSpec:
    """Where the world file is and which geom group holds its static building."""

    path: Path
    static_group: int = 0
    #: if set, only geoms whose name starts with it can be stood on (the project's worlds
    #: name their walkable surfaces floor_*); any other static geom is an obstacle whatever
    #: its height (a low belt frame, a table).  None: judge by height and slope alone.
    walkable_prefix: str | None = None


class MapError(ValueError):
    """The world cannot be mapped (missing file, no static geoms, bad group)."""


@dataclass
class TraversabilityMap:
    """Grid arrays, row index = y, column index = x; cell (j, i) is centred at
    (x0 + (i + 0.5) * res, y0 + (j + 0.5) * res)."""

    x0: float
    y0: float
    resolution: float
    height: np.ndarray        # float32 (ny, nx); NaN where a ray hit nothing
    step: np.ndarray          # float32: largest |dz| to an 8-neighbour that counts as a step
    slope_deg: np.ndarray     # float32: steepest non-step gradient to an 8-neighbour
    terrain_ok: np.ndarray    # bool: the cell itself can be stood on
    free: np.ndarray          # bool (yaw_bins, ny, nx): the footprint centred here fits
    params: MapParams
    sites: dict[str, tuple[float, float, float, float]]  # name -> (x, y, z, yaw)
    world_hash: str
    build_s: float = 0.0

    # --- geometry --------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        return self.height.shape  # type: ignore[return-value]

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(xmin, xmax, ymin, ymax) of the grid."""
        ny, nx = self.shape
        return (self.x0, self.x0 + nx * self.resolution, self.y0, self.y0 + ny * self.resolution)

    def contains(self, x, y) -> np.ndarray | bool:
        xmin, xmax, ymin, ymax = self.extent
        return (np.asarray(x) >= xmin) & (np.asarray(x) < xmax) & (np.asarray(y) >= ymin) & (np.asarray(y) < ymax)

    def cell(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Row and column of points (clipped to the grid; check `contains` first)."""
        ny, nx = self.shape
        i = np.clip(np.floor((np.asarray(x) - self.x0) / self.resolution).astype(np.int64), 0, nx - 1)
        j = np.clip(np.floor((np.asarray(y) - self.y0) / self.resolution).astype(np.int64), 0, ny - 1)
        return j, i

    def centre(self, j, i) -> tuple[np.ndarray, np.ndarray]:
        return (self.x0 + (np.asarray(i) + 0.5) * self.resolution,
                self.y0 + (np.asarray(j) + 0.5) * self.resolution)

    def yaw_bin(self, yaw) -> np.ndarray:
        k = self.params.yaw_bins
        return np.round(np.mod(np.asarray(yaw), np.pi) / (np.pi / k)).astype(np.int64) % k

    def surface(self, x, y) -> np.ndarray:
        j, i = self.cell(x, y)
        return self.height[j, i]

    def pose_free(self, x, y, yaw) -> np.ndarray:
        """Vectorised: does the footprint fit at these poses (False outside the grid)?"""
        x, y, yaw = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float), np.asarray(yaw, float))
        j, i = self.cell(x, y)
        return self.free[self.yaw_bin(yaw), j, i] & self.contains(x, y)

    def free_any_yaw(self) -> np.ndarray:
        """Cells where the footprint fits at some yaw (the reference planner's free space)."""
        return self.free.any(axis=0)

    def to_arrays(self) -> dict[str, np.ndarray]:
        meta = {"x0": self.x0, "y0": self.y0, "resolution": self.resolution, "params": _params_dict(self.params),
                "sites": self.sites, "world_hash": self.world_hash, "format": MAP_FORMAT, "build_s": self.build_s}
        return {"meta": np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8),
                "height": self.height, "step": self.step, "slope_deg": self.slope_deg,
                "terrain_ok": self.terrain_ok,
                "free_bits": np.packbits(self.free, axis=-1), "free_nx": np.array(self.free.shape[-1])}

    @classmethod
    def from_arrays(cls, arrays) -> "TraversabilityMap":
        meta = json.loads(bytes(arrays["meta"]).decode())
        if meta.get("format") != MAP_FORMAT:
            raise MapError(f"cached map has format {meta.get('format')}, expected {MAP_FORMAT}")
        p = meta["params"]
        params = MapParams(**{**p, "robot": RobotSpec(**p["robot"])})
        free = np.unpackbits(arrays["free_bits"], axis=-1, count=int(arrays["free_nx"])).astype(bool)
        return cls(x0=meta["x0"], y0=meta["y0"], resolution=meta["resolution"], height=arrays["height"],
                   step=arrays["step"], slope_deg=arrays["slope_deg"], terrain_ok=arrays["terrain_ok"],
                   free=free, params=params, sites={k: tuple(v) for k, v in meta["sites"].items()},
                   world_hash=meta["world_hash"], build_s=meta.get("build_s", 0.0))


def _params_dict(params: MapParams) -> dict:
    return asdict(params)


# --- hashing and cache ------------------------------------------------------------------
_FILE_ATTR = re.compile(rb'\bfile\s*=\s*"([^"]+)"')
_DIR_ATTR = re.compile(rb'\b(?:meshdir|assetdir)\s*=\s*"([^"]+)"')


def world_hash(path: Path, params: MapParams, static_group: int, walkable_prefix: str | None = None) -> str:
    """sha256 of the world file, every file it references by a file="..." attribute
    (includes, recursively; meshes and height fields, also under meshdir/assetdir), and
    the parameters: a change to anything that can move a surface rebuilds the map."""
    h = hashlib.sha256()
    seen: set[Path] = set()

    def add(p: Path) -> None:
        p = p.resolve()
        if p in seen or not p.is_file():
            return
        seen.add(p)
        data = p.read_bytes()
        h.update(str(p.name).encode() + b"\0" + data)
        dirs = [p.parent] + [p.parent / d.decode() for d in _DIR_ATTR.findall(data)]
        for ref in _FILE_ATTR.findall(data):
            for d in dirs:
                add(d / ref.decode())

    add(Path(path))
    h.update(json.dumps({"params": _params_dict(params), "group": static_group, "walkable": walkable_prefix,
                         "format": MAP_FORMAT},
                        sort_keys=True).encode())
    return h.hexdigest()


def cache_dir() -> Path:
    """$OVERSEER_CACHE, else $XDG_CACHE_HOME/overseer, else ~/.cache/overseer, else a temp dir."""
    candidates = []
    if os.environ.get("OVERSEER_CACHE"):
        candidates.append(Path(os.environ["OVERSEER_CACHE"]))
    base = os.environ.get("XDG_CACHE_HOME") or (Path.home() / ".cache")
    candidates += [Path(base) / "overseer", Path(tempfile.gettempdir()) / "overseer-cache"]
    for c in candidates:
        try:
            (c / "planner").mkdir(parents=True, exist_ok=True)
            probe = c / "planner" / ".probe"
            probe.write_bytes(b"")
            probe.unlink()
            return c / "planner"
        except OSError:
            continue
    raise MapError("no writable cache directory (set OVERSEER_CACHE)")


def load_or_build(world: WorldSpec, params: MapParams | None = None, *, use_cache: bool = True,
                  progress=None) -> TraversabilityMap:
    """The map of `world`: from the cache when the world file and parameters are unchanged."""
    params = params or MapParams()
    path = Path(world.path)
    if not path.is_file():
        raise MapError(f"world file not found: {path}")
    digest = world_hash(path, params, world.static_group, world.walkable_prefix)
    cached = None
    if use_cache:
        cached = cache_dir() / f"map-{digest[:24]}.npz"
        if cached.is_file():
            try:
                with np.load(cached) as arrays:
                    tmap = TraversabilityMap.from_arrays(arrays)
                if tmap.world_hash == digest:
                    return tmap
            except Exception:  # a truncated or stale cache file is rebuilt, never trusted
                pass
    tmap = build(world, params, digest=digest, progress=progress)
    if cached is not None:
        tmp = cached.with_suffix(f".{os.getpid()}.tmp.npz")
        np.savez_compressed(tmp, **tmap.to_arrays())
        os.replace(tmp, cached)
    return tmap


# --- building ---------------------------------------------------------------------------
def build(world: WorldSpec, params: MapParams | None = None, *, digest: str = "",
          progress=None) -> TraversabilityMap:
    """Ray-cast the static geoms and classify every cell (no cache)."""
    import mujoco

    params = params or MapParams()
    say = progress or (lambda msg: None)
    t0 = time.perf_counter()
    if not 0 <= world.static_group < 6:
        raise MapError(f"static geom group must be 0..5, got {world.static_group}")
    try:
        model = mujoco.MjModel.from_xml_path(str(world.path))
    except Exception as exc:
        raise MapError(f"cannot load world {world.path}: {exc}") from None
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)

    static = np.flatnonzero(model.geom_group == world.static_group)
    if static.size == 0:
        raise MapError(f"world {world.path} has no geoms in group {world.static_group}")
    lo, hi = _static_extent(model, data, static)
    res = params.resolution
    x0, y0 = lo[0] - params.border, lo[1] - params.border
    nx = int(np.ceil((hi[0] + params.border - x0) / res))
    ny = int(np.ceil((hi[1] + params.border - y0) / res))
    say(f"ray casting {nx}x{ny} cells at {res} m, geom group {world.static_group}")
    height, geomid = _cast_heights(model, data, world.static_group, x0, y0, nx, ny, res, top=hi[2] + 1.0)

    step, slope = _steps_and_slopes(height, res, params.step_threshold())
    rb = params.robot
    terrain_ok = np.isfinite(height) & (step <= rb.climb) & (slope <= rb.max_slope_deg)
    if world.walkable_prefix is not None:
        walkable = np.array([(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or "")
                             .startswith(world.walkable_prefix) for g in range(model.ngeom)] + [False])
        terrain_ok &= walkable[geomid]  # geomid -1 (no hit) indexes the trailing False
    say(f"footprint dilation over {params.yaw_bins} yaw bins")
    free = _footprint_free(terrain_ok, res, params)
    sites = {}
    for k in range(model.nsite):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_SITE, k)
        if name:
            # position and heading (the site's x axis projected on the floor)
            xmat = data.site_xmat[k].reshape(3, 3)
            yaw = float(np.arctan2(xmat[1, 0], xmat[0, 0]))
            sites[name] = tuple(float(v) for v in data.site_xpos[k]) + (yaw,)
    return TraversabilityMap(x0=float(x0), y0=float(y0), resolution=res, height=height.astype(np.float32),
                             step=step.astype(np.float32), slope_deg=slope.astype(np.float32),
                             terrain_ok=terrain_ok, free=free, params=params, sites=sites,
                             world_hash=digest, build_s=time.perf_counter() - t0)


def _static_extent(model, data, geoms: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World-frame AABB of the static geoms, ignoring infinite planes (the floor)."""
    import mujoco

    los, his = [], []
    for g in geoms:
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE:
            continue
        centre, half = model.geom_aabb[g, :3], model.geom_aabb[g, 3:]
        rot = data.geom_xmat[g].reshape(3, 3)
        c = data.geom_xpos[g] + rot @ centre
        r = np.abs(rot) @ half
        los.append(c - r)
        his.append(c + r)
    if not los:
        raise MapError("the static geoms are only planes: the map has no extent")
    return np.min(los, axis=0), np.max(his, axis=0)


def _cast_heights(model, data, group: int, x0, y0, nx, ny, res, top: float) -> np.ndarray:
    """Surface height and the geom hit (-1: none) per cell with one mj_multiRay call.

    mj_multiRay shoots rays from one point, so the point is put FAR above the map centre
    (at least 1e4 m, and 2000 map half-diagonals): every ray is aimed at its cell centre
    at the building's top and is vertical to within 1/2000 rad, so a hit lands at most
    0.5 mm per metre below the top off its cell centre (1.5 mm for a 3 m building,
    against 40 mm cells); the heights are exact at the hit points.  Only the static group
    is enabled in the geomgroup mask.
    """
    import mujoco

    far = max(1.0e4, 2000.0 * 0.5 * float(np.hypot(nx * res, ny * res)))
    xs = x0 + (np.arange(nx) + 0.5) * res
    ys = y0 + (np.arange(ny) + 0.5) * res
    cx, cy = xs.mean(), ys.mean()
    gx, gy = np.meshgrid(xs, ys)
    origin = np.array([cx, cy, top + far])
    # aim every ray at its cell centre at the building's top height
    vec = np.stack([gx.ravel() - cx, gy.ravel() - cy, np.full(gx.size, -far)], axis=1)
    vec /= np.linalg.norm(vec, axis=1, keepdims=True)
    n = gx.size
    mask = np.zeros(6, np.uint8)
    mask[group] = 1
    geomid = np.full(n, -1, np.int32)
    dist = np.full(n, -1.0)
    mujoco.mj_multiRay(model, data, origin, np.ascontiguousarray(vec).ravel(), mask, 1, -1, geomid, dist,
                       None, n, 2 * far + top + 100.0)
    z = origin[2] + dist * vec[:, 2]
    z[dist < 0] = np.nan
    geomid[dist < 0] = -1
    return z.reshape(ny, nx), geomid.reshape(ny, nx)


_NEIGHBOURS = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]


def _shifted(a: np.ndarray, dj: int, di: int, fill=np.nan) -> np.ndarray:
    """out[j, i] = a[j + dj, i + di] (fill outside)."""
    out = np.full_like(a, fill)
    ny, nx = a.shape
    out[max(0, -dj):ny - max(0, dj), max(0, -di):nx - max(0, di)] = \
        a[max(0, dj):ny - max(0, -dj) or None, max(0, di):nx - max(0, -di) or None]
    return out


def _steps_and_slopes(height: np.ndarray, res: float, step_detect: float) -> tuple[np.ndarray, np.ndarray]:
    """Per cell: the largest height jump to an 8-neighbour that is a step (|dz| > step_detect;
    a neighbour with no surface counts as an infinite step), and the steepest slope (deg)
    over the neighbour differences that are not steps."""
    step = np.zeros_like(height)
    grad = np.zeros_like(height)
    with np.errstate(invalid="ignore"):
        for dj, di in _NEIGHBOURS:
            dz = np.abs(_shifted(height, dj, di) - height)
            dz = np.where(np.isnan(dz), np.inf, dz)
            is_step = dz > step_detect
            step = np.maximum(step, np.where(is_step, dz, 0.0))
            grad = np.maximum(grad, np.where(is_step, 0.0, dz / (res * np.hypot(dj, di))))
    step[np.isnan(height)] = np.inf
    return step, np.degrees(np.arctan(grad))


def footprint_kernel(res: float, length: float, width: float, yaws) -> np.ndarray:
    """Boolean structuring element: the cells a length x width rectangle centred on a cell
    centre touches, for any of the given yaws (union), with half a cell of slack."""
    half_diag = 0.5 * np.hypot(length, width)
    r = int(np.ceil(half_diag / res)) + 1
    off = np.arange(-r, r + 1) * res
    gx, gy = np.meshgrid(off, off)
    kern = np.zeros(gx.shape, bool)
    slack = 0.5 * res * np.sqrt(2.0)  # a cell counts when any part of it may be under the body
    for yaw in np.atleast_1d(yaws):
        c, s = np.cos(yaw), np.sin(yaw)
        u = c * gx + s * gy
        v = -s * gx + c * gy
        kern |= (np.abs(u) <= 0.5 * length + slack) & (np.abs(v) <= 0.5 * width + slack)
    return kern


def _footprint_free(terrain_ok: np.ndarray, res: float, params: MapParams) -> np.ndarray:
    """free[k] = cells where the footprint at yaw bin k covers only terrain_ok cells.

    The kernel of bin k is the union of the footprints over the bin's whole yaw interval,
    so a pose that rounds to bin k is checked conservatively."""
    rb = params.robot
    k_bins = params.yaw_bins
    blocked = ~terrain_ok
    out = np.zeros((k_bins,) + terrain_ok.shape, bool)
    width = np.pi / k_bins
    for k in range(k_bins):
        yaws = k * width + np.linspace(-0.5 * width, 0.5 * width, 5)
        kern = footprint_kernel(res, rb.length + 2 * rb.margin, rb.width + 2 * rb.margin, yaws)
        # a cell outside the grid counts as blocked (border_value=1)
        out[k] = ~ndimage.binary_dilation(blocked, structure=kern, border_value=1)
    return out
