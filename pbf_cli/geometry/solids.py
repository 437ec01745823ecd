"""Shapes of the scene -> world-space solids: bounds, inside tests, signed distance grids.

The only module that knows trimesh's meshes (the solver receives arrays). A shape is a box, a
sphere (3D) or circle (2D), a polygon (2D) or a closed triangle mesh (3D), with `scale`, `rotate`
and `translate` applied in that order. Everything is NumPy and deterministic:

- inside tests: analytic for primitives, ray parity for meshes (mesh_query.py);
- signed distance grids (negative inside) in world axes at t = 0, spacing/2 cells, reaching a
  kernel radius and a spacing beyond the surface and clamped there: exact for primitives; for
  meshes from mesh_query.mesh_distance.
"""

from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..errors import SceneError
from .exact import apply, closed_surface, compose, norm, norm_rows, sin_cos
from .mesh_query import mesh_distance, mesh_inside  # noqa: F401 - mesh_inside re-exported

if TYPE_CHECKING:  # annotations only: geometry sits below the scene package
    from ..scene.schema import Shape

SDF_CELL = 0.5  # grid cell of a signed distance field, in particle spacings


# --------------------------------------------------------------------------- transforms
def rotation(dim: int, rotate) -> np.ndarray:
    """Degrees about x, then y, then z (3D); one angle about z (2D)."""
    if dim == 2:
        s, c = sin_cos(math.radians(rotate[0]))
        return np.array([[c, -s], [s, c]])
    out = np.eye(3)
    for axis, deg in enumerate(rotate):
        s, c = sin_cos(math.radians(deg))
        i, j = [(1, 2), (2, 0), (0, 1)][axis]
        r = np.eye(3)
        r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
        out = compose(r, out)
    return out


@functools.lru_cache(maxsize=8)
def _read_mesh(path: str, sha256: str) -> tuple[np.ndarray, np.ndarray, bool]:
    """(vertices, faces, closed) of a mesh file; ValueError with a reason when it is not one."""
    import trimesh

    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as e:  # noqa: BLE001 - trimesh raises many kinds for a bad file
        raise ValueError(f"not a mesh trimesh can read ({type(e).__name__}: {e})") from None
    if not isinstance(mesh, trimesh.Trimesh):
        raise ValueError("not a triangle mesh")
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    if len(faces) == 0 or len(vertices) == 0:
        raise ValueError("no triangles in it (an empty mesh, or not a mesh file)")
    if not np.isfinite(vertices).all():
        raise ValueError("the mesh has NaN or infinite vertex coordinates")
    closed = closed_surface(faces, vertices)
    return vertices, faces, closed


# --------------------------------------------------------------------------- solids
@dataclass(frozen=True)
class Solid:
    """A shape in world coordinates (at t = 0 for an obstacle)."""

    dim: int
    kind: str
    lo: np.ndarray  # bounds [m]
    hi: np.ndarray
    rot: np.ndarray  # local -> world rotation
    centre: np.ndarray  # box: local min/max scaled; sphere: world centre
    half: np.ndarray  # box: half extents (scaled); sphere: radius in [0]
    translate: np.ndarray
    polygon: np.ndarray | None = None  # (K, 2) world vertices
    triangles: np.ndarray | None = None  # (F, 3, 3) world triangles
    closed: bool = True

    @property
    def faces(self) -> int:
        return 0 if self.triangles is None else len(self.triangles)

    def inside(self, p: np.ndarray) -> np.ndarray:
        if self.kind == "mesh":
            return mesh_inside(self.triangles, p)
        return self.signed_distance(p) < 0.0

    def signed_distance(self, p: np.ndarray) -> np.ndarray:
        """Exact for primitives; meshes go through sdf_grid()."""
        p = np.asarray(p, dtype=np.float64)
        if self.kind == "box":
            q = apply(p - self.translate, self.rot.T) - self.centre  # R^T (p - T) - c
            d = np.abs(q) - self.half
            outside = norm_rows(np.maximum(d, 0.0))
            return outside + np.minimum(d.max(axis=1), 0.0)
        if self.kind == "sphere":
            return norm_rows(p - self.centre) - self.half[0]
        if self.kind == "polygon":
            return polygon_sdf(self.polygon, p)
        raise ValueError("a mesh has no analytic distance; use sdf_grid")


def build_solid(shape: Shape, dim: int, src: str, key: str, translate=None) -> Solid:
    """World solid of a scene shape; SceneError naming the key when the shape is unusable."""
    scale = np.asarray(shape.scale, dtype=np.float64)
    rot = rotation(dim, shape.rotate)
    t = np.asarray(translate if translate is not None else shape.translate, dtype=np.float64)
    k = shape.kind
    if k == "box":
        lo, hi = np.asarray(shape.box_min) * scale, np.asarray(shape.box_max) * scale
        corners = apply(np.array(list(itertools.product(*zip(lo, hi)))), rot) + t
        return Solid(dim, k, corners.min(0), corners.max(0), rot, (lo + hi) / 2, (hi - lo) / 2, t)
    if k in ("sphere", "circle"):
        if not np.allclose(scale, scale[0], rtol=1e-12, atol=0.0):
            raise SceneError(src, f"{key}.scale", f"a {k} needs one uniform scale, got "
                                                  f"{list(shape.scale)}")
        c = apply(np.asarray(shape.centre) * scale, rot) + t
        r = shape.radius * scale[0]
        return Solid(dim, "sphere", c - r, c + r, rot, c, np.array([r]), t)
    if k == "polygon":
        pts = apply(np.asarray(shape.polygon) * scale, rot) + t
        return Solid(dim, k, pts.min(0), pts.max(0), rot, np.zeros(dim), np.zeros(dim), t,
                     polygon=pts)
    path = Path(shape.mesh_path)
    try:
        vertices, faces, closed = _read_mesh(str(path), shape.mesh_sha256)
    except ValueError as e:
        raise SceneError(src, f"{key}.mesh", f"{shape.mesh}: {e}") from None
    world = apply(vertices * scale, rot) + t
    tris = world[faces]
    area = norm_rows(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]))
    tris = tris[area > 0.0]
    if len(tris) == 0:
        raise SceneError(src, f"{key}.mesh", f"{shape.mesh}: every triangle has zero area")
    used = world[np.unique(faces)]
    return Solid(dim, "mesh", used.min(0), used.max(0), rot, np.zeros(3), np.zeros(3), t,
                 triangles=tris, closed=closed)


def polygon_sdf(poly: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Signed distance to a closed polygon (negative inside), crossing parity for the sign."""
    p = np.asarray(p, dtype=np.float64)
    a, b = poly, np.roll(poly, -1, axis=0)
    best = np.full(len(p), np.inf)
    inside = np.zeros(len(p), dtype=bool)
    for (ax, ay), (bx, by) in zip(a, b):
        ex, ey = bx - ax, by - ay
        px, py = p[:, 0] - ax, p[:, 1] - ay
        u = np.clip((px * ex + py * ey) / (ex * ex + ey * ey), 0.0, 1.0)
        qx, qy = px - u * ex, py - u * ey
        best = np.minimum(best, np.sqrt(qx * qx + qy * qy))
        crosses = (ay > p[:, 1]) != (by > p[:, 1])
        with np.errstate(divide="ignore", invalid="ignore"):
            xc = ax + (p[:, 1] - ay) * ex / (by - ay)
        inside ^= crosses & (xc > p[:, 0])
    return np.where(inside, -best, best)


@dataclass(frozen=True)
class GridSpec:
    origin: tuple[float, ...]  # world position of grid point 0 [m]
    cell: float  # [m]
    shape: tuple[int, ...]  # points per axis
    reach: float  # distances are exact up to this and clamped to it beyond [m]

    @property
    def points(self) -> int:
        return math.prod(self.shape)

    def coordinates(self) -> np.ndarray:
        axes = [self.origin[a] + self.cell * np.arange(n) for a, n in enumerate(self.shape)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(self.shape))


def grid_spec(solid: Solid, spacing: float, h: float) -> GridSpec:
    """The grid of a solid's distance field: its bounds grown by the kernel radius and a cell."""
    cell = SDF_CELL * spacing
    reach = h + spacing
    lo = solid.lo - reach - cell
    n = np.ceil((solid.hi + reach + cell - lo) / cell).astype(int) + 1
    return GridSpec(tuple(float(x) for x in lo), cell, tuple(int(x) for x in n), reach)


def sdf_bytes(spec: GridSpec) -> int:
    """Solver memory of one distance field: value and unit gradient per point, float32."""
    return 4 * (len(spec.shape) + 1) * spec.points


def sdf_grid(solid: Solid, spacing: float, h: float) -> tuple[GridSpec, np.ndarray]:
    """(spec, values) with values (points, dim + 1) float32: signed distance clamped to
    +-reach, then the unit outward gradient (central differences; zero where flat)."""
    spec = grid_spec(solid, spacing, h)
    pts = spec.coordinates()
    if solid.kind == "mesh":
        dist = mesh_distance(solid.triangles, spec)
        d = np.where(mesh_inside(solid.triangles, pts), -dist, dist)
    else:
        d = solid.signed_distance(pts)
    d = np.clip(d, -spec.reach, spec.reach).reshape(spec.shape)
    grad = np.stack(np.gradient(d, spec.cell), axis=-1).reshape(-1, len(spec.shape))
    norm = norm_rows(grad)[:, None]
    grad = np.where(norm > 1e-9, grad / np.maximum(norm, 1e-30), 0.0)
    return spec, np.column_stack([d.reshape(-1), grad]).astype(np.float32)


# --------------------------------------------------------------------------- output
def surface_ply(solid: Solid, segments: int = 48) -> bytes:
    """The solid's surface as a binary PLY mesh in world coordinates (2D: the outline extruded
    by +-0.5 in z, sides only), for Houdini or Blender to show next to the fluid."""
    import trimesh

    if solid.kind == "mesh":
        # corners merged where exactly equal (trimesh's merge rounds, and read differently
        # under an emulated CPU: docs/portability.md)
        corners, index = np.unique(solid.triangles.reshape(-1, 3), axis=0, return_inverse=True)
        mesh = trimesh.Trimesh(corners, np.asarray(index).reshape(-1, 3), process=False)
    elif solid.dim == 3 and solid.kind == "box":
        box = trimesh.creation.box(extents=2 * solid.half)
        v = apply(box.vertices + solid.centre, solid.rot) + solid.translate
        mesh = trimesh.Trimesh(v, box.faces, process=False)
    elif solid.dim == 3:
        ball = trimesh.creation.icosphere(subdivisions=3, radius=float(solid.half[0]))
        mesh = trimesh.Trimesh(ball.vertices + solid.centre, ball.faces, process=False)
    else:
        mesh = _extruded_outline(_outline(solid, segments))
    return mesh.export(file_type="ply", encoding="binary")


def _outline(solid: Solid, segments: int) -> np.ndarray:
    if solid.kind == "polygon":
        return solid.polygon
    if solid.kind == "box":
        c, e = solid.centre, solid.half
        local = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * e + c
        return apply(local, solid.rot) + solid.translate
    sin, cos = sin_cos(np.linspace(0.0, 2.0 * math.pi, segments, endpoint=False))
    return solid.centre + solid.half[0] * np.column_stack([cos, sin])


def _extruded_outline(pts: np.ndarray):
    import trimesh

    k = len(pts)
    v = np.vstack([np.column_stack([pts, np.full(k, -0.5)]), np.column_stack([pts, np.full(k, 0.5)])])
    i = np.arange(k)
    j = (i + 1) % k
    faces = np.concatenate([np.column_stack([i, j, j + k]), np.column_stack([i, j + k, i + k])])
    return trimesh.Trimesh(v, faces, process=False)


# --------------------------------------------------------------------------- scene obstacles
def obstacle_solids(scene) -> list[Solid]:
    """World solids of the scene's obstacles at t = 0."""
    return [build_solid(o.shape, scene.dim, scene.source, f"obstacle[{k}]")
            for k, o in enumerate(scene.obstacles)]


def obstacle_fields(scene, spacing: float, h: float) -> list[tuple]:
    """What the solver's boundary takes: (origin, cell, shape, values) per obstacle."""
    out = []
    for solid in obstacle_solids(scene):
        spec, values = sdf_grid(solid, spacing, h)
        out.append((spec.origin, spec.cell, spec.shape, values))
    return out


def obstacle_shifts(scene, t: float) -> np.ndarray:
    """(K, dim) translation of each obstacle at time t relative to t = 0."""
    return np.array([np.subtract(o.translation(t), o.translation(0.0))
                     for o in scene.obstacles], dtype=np.float64).reshape(-1, scene.dim)


def obstacle_poses(scene, t: float) -> tuple[np.ndarray, np.ndarray | None]:
    """(shifts (K, dim), rotations (K, dim, dim) or None when no obstacle turns): each obstacle
    at time t is rotation @ x + shift of itself at t = 0 (the solver's boundary takes these)."""
    shifts = obstacle_shifts(scene, t)
    if not any(o.turning for o in scene.obstacles):
        return shifts, None
    rots = np.broadcast_to(np.eye(scene.dim), (len(scene.obstacles), scene.dim, scene.dim)).copy()
    for k, o in enumerate(scene.obstacles):
        if o.turning:
            r, shift = o.pose(t)
            rots[k], shifts[k] = r, shift
    return shifts, rots


def solid_points(solid: Solid) -> tuple[np.ndarray, float]:
    """(points, pad): the solid lies within pad of the convex hull of the points (world, t = 0)."""
    if solid.kind == "sphere":
        return solid.centre[None, :], float(solid.half[0])
    if solid.kind == "box":
        corners = np.array(list(itertools.product(*zip(solid.centre - solid.half,
                                                       solid.centre + solid.half))))
        return apply(corners, solid.rot) + solid.translate, 0.0
    if solid.kind == "polygon":
        return solid.polygon, 0.0
    return solid.triangles.reshape(-1, solid.dim), 0.0


def _turning_keys(o) -> list[float]:
    """The times at which a keyframed turn is sampled: each key and 16 steps between."""
    times = [k[0] for k in o.keyframes]
    return sorted({ta + (tb - ta) * i / 16 for ta, tb in zip(times, times[1:])
                   for i in range(16)} | set(times))


def swept_bounds(o, solid: Solid) -> tuple[list[float], list[float]]:
    """(lo, hi) the turning obstacle `o` reaches over its motion: exact for a constant angular
    velocity (each hull point's circle about the axis, then the translation's extremes); for
    keyframed turns its bounds at each key and 16 poses between (slerp stays near its chord)."""
    pts, pad = solid_points(solid)
    if o.angular_velocity:
        p = np.asarray(o.pivot, dtype=np.float64)
        rel = pts - p
        if solid.dim == 2:
            r = norm_rows(rel)
            lo, hi = p - r.max() - pad, p + r.max() + pad
        else:
            k = np.asarray(o.angular_velocity, dtype=np.float64)
            k = k / norm(k)
            along = apply(rel, k[None, :])[:, 0]
            centre = p + along[:, None] * k
            rho = norm_rows(rel - along[:, None] * k)
            reach = rho[:, None] * np.sqrt(np.maximum(1.0 - k * k, 0.0))[None, :]
            lo, hi = (centre - reach).min(0) - pad, (centre + reach).max(0) + pad
        shifts = np.array([np.subtract(k[1], o.translation(0.0)) for k in o.keyframes]
                          or [np.zeros(solid.dim)])
        return list(lo + shifts.min(0)), list(hi + shifts.max(0))
    lo, hi = np.full(solid.dim, np.inf), np.full(solid.dim, -np.inf)
    for t in _turning_keys(o):
        r, shift = o.pose(t)
        moved = apply(pts, np.asarray(r)) + np.asarray(shift)
        lo, hi = np.minimum(lo, moved.min(0) - pad), np.maximum(hi, moved.max(0) + pad)
    return list(lo), list(hi)


def obstacle_speed(o, solid: Solid) -> float:
    """The fastest any point of obstacle `o` moves [m/s]: its translation's speed plus its
    turn's rate times the farthest point from what it turns about (its tips)."""
    from .motion import keyframe_speed, quat_angle, quat_from_euler

    speed = keyframe_speed(o.translation_keys) if o.keyframes else 0.0
    if not o.turning:
        return speed
    pts, pad = solid_points(solid)
    if o.angular_velocity:
        rate = norm(o.angular_velocity)
        rel = pts - np.asarray(o.pivot)
        if solid.dim == 3:  # the distance from the axis
            k = np.asarray(o.angular_velocity) / rate
            rel = rel - apply(rel, k[None, :])[:, 0][:, None] * k
        return speed + rate * (float(norm_rows(rel).max()) + pad)
    keys = o.keyframes
    if solid.dim == 2:
        angles = [math.radians(abs(b[2][0] - a[2][0])) for a, b in zip(keys, keys[1:])]
    else:
        angles = [quat_angle(quat_from_euler(a[2]), quat_from_euler(b[2]))
                  for a, b in zip(keys, keys[1:])]
    rate = max(g / (b[0] - a[0]) for g, a, b in zip(angles, keys, keys[1:]))
    arm = float(norm_rows(pts - np.asarray(o.translation(0.0))).max()) + pad
    return speed + rate * arm


def obstacle_memory(scene, spacing: float, h: float) -> int:
    return sum(sdf_bytes(grid_spec(s, spacing, h)) for s in obstacle_solids(scene))


def describe_obstacles(scene, spacing: float, h: float) -> list[str]:
    """`pbf validate` lines: each obstacle's source, size, bounds, motion and memory."""
    lines = []
    for o, solid in zip(scene.obstacles, obstacle_solids(scene)):
        spec = grid_spec(solid, spacing, h)
        what = (f"mesh {o.shape.mesh} ({solid.faces} triangles, "
                f"{'closed' if solid.closed else 'NOT closed'})" if solid.kind == "mesh"
                else o.shape.kind)
        motion = ", static"
        if o.moving and o.keyframes:
            motion = (f", {'turning and ' if o.keyed_rotation and o.turning else ''}moving "
                      f"along {len(o.keyframes)} keyframes" + (" (repeating)" if o.repeat else ""))
        if o.angular_velocity and o.turning:
            motion = ("" if motion == ", static" else motion) + \
                (f", turning at {norm(o.angular_velocity):g} rad/s about "
                 f"[{', '.join(f'{x:g}' for x in o.pivot)}]")
        if o.turning:
            motion += f" (its tips up to {obstacle_speed(o, solid):.3g} m/s)"
        box = "[" + ", ".join(f"{x:g}" for x in solid.lo) + "] .. [" + \
            ", ".join(f"{x:g}" for x in solid.hi) + "] m"
        lines.append(f"obstacle:    {o.name}: {what}, bounds {box}{motion}; distance grid "
                     f"{'x'.join(map(str, spec.shape))} ({sdf_bytes(spec) / 2**20:.1f} MiB)")
    return lines
