"""Shapes of the scene -> world-space solids: bounds, inside tests, signed distance grids.

The only module that knows trimesh's meshes (the solver receives arrays). A shape is a box, a
sphere (3D) or circle (2D), a polygon (2D) or a closed triangle mesh (3D), with `scale`, `rotate`
and `translate` applied in that order. Everything is NumPy and deterministic:

- inside tests: analytic for primitives; for meshes, the parity of the crossings of a ray along
  +x, with a consistent tie rule on shared edges and vertices (a ray through an edge counts it
  once), so lattice points on a mesh's grid lines are classified exactly once;
- signed distance grids (negative inside) in world axes at t = 0, spacing/2 cells, reaching the
  kernel radius beyond the surface and clamped to it there: exact for primitives; for meshes,
  exact point-triangle distances near each triangle, carried outwards by passing each grid
  point's nearest triangle on to its neighbours (a closest-feature sweep).
"""

from __future__ import annotations

import functools
import hashlib
import itertools
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .scene import SceneError, Shape

SDF_CELL = 0.5  # grid cell of a signed distance field, in particle spacings


# --------------------------------------------------------------------------- transforms
def rotation(dim: int, rotate) -> np.ndarray:
    """Degrees about x, then y, then z (3D); one angle about z (2D)."""
    if dim == 2:
        a = math.radians(rotate[0])
        return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    out = np.eye(3)
    for axis, deg in enumerate(rotate):
        a = math.radians(deg)
        c, s = math.cos(a), math.sin(a)
        i, j = [(1, 2), (2, 0), (0, 1)][axis]
        r = np.eye(3)
        r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
        out = r @ out
    return out


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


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
    closed = bool(trimesh.Trimesh(vertices, faces, process=True).is_watertight)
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
            q = (p - self.translate) @ self.rot - self.centre  # R^T (p - T) - c
            d = np.abs(q) - self.half
            outside = np.linalg.norm(np.maximum(d, 0.0), axis=1)
            return outside + np.minimum(d.max(axis=1), 0.0)
        if self.kind == "sphere":
            return np.linalg.norm(p - self.centre, axis=1) - self.half[0]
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
        corners = np.array(list(itertools.product(*zip(lo, hi)))) @ rot.T + t
        return Solid(dim, k, corners.min(0), corners.max(0), rot, (lo + hi) / 2, (hi - lo) / 2, t)
    if k in ("sphere", "circle"):
        if not np.allclose(scale, scale[0], rtol=1e-12, atol=0.0):
            raise SceneError(src, f"{key}.scale", f"a {k} needs one uniform scale, got "
                                                  f"{list(shape.scale)}")
        c = rot @ (np.asarray(shape.centre) * scale) + t
        r = shape.radius * scale[0]
        return Solid(dim, "sphere", c - r, c + r, rot, c, np.array([r]), t)
    if k == "polygon":
        pts = (np.asarray(shape.polygon) * scale) @ rot.T + t
        return Solid(dim, k, pts.min(0), pts.max(0), rot, np.zeros(dim), np.zeros(dim), t,
                     polygon=pts)
    path = Path(shape.mesh_path)
    try:
        vertices, faces, closed = _read_mesh(str(path), shape.mesh_sha256)
    except ValueError as e:
        raise SceneError(src, f"{key}.mesh", f"{shape.mesh}: {e}") from None
    world = (vertices * scale) @ rot.T + t
    tris = world[faces]
    area = np.linalg.norm(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1)
    tris = tris[area > 0.0]
    if len(tris) == 0:
        raise SceneError(src, f"{key}.mesh", f"{shape.mesh}: every triangle has zero area")
    used = world[np.unique(faces)]
    return Solid(dim, "mesh", used.min(0), used.max(0), rot, np.zeros(3), np.zeros(3), t,
                 triangles=tris, closed=closed)


# --------------------------------------------------------------------------- inside tests
def _edge_coefficients(u, v):
    """Edge u-v in the (y, z) plane as E(p) = A p_y + B p_z + C, the orientation of p, computed
    from the lexicographically smaller end, so both triangles sharing an edge get the very same
    numbers (a point on the edge is given to exactly one of them by the tie rule)."""
    swap = (u[:, 0] > v[:, 0]) | ((u[:, 0] == v[:, 0]) & (u[:, 1] > v[:, 1]))
    a = np.where(swap[:, None], v, u)
    b = np.where(swap[:, None], u, v)
    sign = np.where(swap, -1.0, 1.0)
    A, B = -(b[:, 1] - a[:, 1]), b[:, 0] - a[:, 0]
    C = -(A * a[:, 0] + B * a[:, 1])
    return sign * A, sign * B, sign * C, A, B, C, sign


def _accept(w, d):
    """Inside an edge (w > 0), or on it and the edge is one the tie rule gives this triangle:
    antisymmetric in the edge direction d, so exactly one of two neighbours takes the point."""
    tie = (d[:, 1] > 0) | ((d[:, 1] == 0) & (d[:, 0] > 0))
    return (w > 0) | ((w == 0) & tie)


def ray_crossings(tris: np.ndarray, yz: np.ndarray, chunk: int = 2_000_000):
    """Crossings of the lines through the (y, z) points `yz` along x with the triangles:
    (line index, x of the crossing) arrays, each crossing listed once (tie rule on edges)."""
    t_yz = tris[:, :, 1:]
    edges = [_edge_coefficients(t_yz[:, i], t_yz[:, (i + 1) % 3]) for i in range(3)]
    area = edges[0][0] * t_yz[:, 2, 0] + edges[0][1] * t_yz[:, 2, 1] + edges[0][2]
    keep = area != 0
    tris, t_yz, area = tris[keep], t_yz[keep], area[keep]
    edges = [tuple(c[keep] for c in e) for e in edges]
    s = np.sign(area)
    lo, hi = t_yz.min(axis=1), t_yz.max(axis=1)
    # Buckets over (y, z): each triangle is listed in every bucket its bounds touch.
    span = float(np.max(yz.max(0) - yz.min(0))) if len(yz) else 1.0
    size = max(float(np.median(hi - lo)) * 2.0, span / 512.0, 1e-12)
    origin = np.minimum(lo.min(0), yz.min(0))
    b_lo = np.floor((lo - origin) / size).astype(np.int64)
    b_hi = np.floor((hi - origin) / size).astype(np.int64)
    width = int(max(b_hi[:, 1].max(), np.floor((yz[:, 1].max() - origin[1]) / size)) + 1)
    counts = (b_hi - b_lo + 1).prod(axis=1)
    tri_of = np.repeat(np.arange(len(tris)), counts)
    local = np.arange(len(tri_of)) - np.repeat(np.cumsum(counts) - counts, counts)
    ny = np.repeat(b_hi[:, 0] - b_lo[:, 0] + 1, counts)
    key = (np.repeat(b_lo[:, 0], counts) + local % ny) * width + \
        np.repeat(b_lo[:, 1], counts) + local // ny
    order = np.argsort(key, kind="stable")
    key, tri_of = key[order], tri_of[order]
    pb = np.floor((yz - origin) / size).astype(np.int64)
    pkey = pb[:, 0] * width + pb[:, 1]
    start = np.searchsorted(key, pkey, side="left")
    n_pairs = np.searchsorted(key, pkey, side="right") - start
    bounds = np.concatenate([[0], np.cumsum(n_pairs)])
    lines, xs = [], []
    first = 0
    while first < len(yz):
        last = max(int(np.searchsorted(bounds, bounds[first] + chunk, side="right")) - 1,
                   first + 1)
        sel = np.arange(first, min(last, len(yz)))
        reps = n_pairs[sel]
        pid = np.repeat(sel, reps)
        tid = tri_of[np.repeat(start[sel], reps) + np.arange(len(pid))
                     - np.repeat(np.cumsum(reps) - reps, reps)]
        p, st = yz[pid], s[tid]
        hit = np.ones(len(pid), dtype=bool)
        w = []
        for (ea, eb, ec, A, B, _, sign) in edges:
            wi = st * (ea[tid] * p[:, 0] + eb[tid] * p[:, 1] + ec[tid])
            # the edge direction with the interior on its left: (B, -A) of the canonical edge
            d = np.column_stack([B[tid], -A[tid]]) * (st * sign[tid])[:, None]
            hit &= _accept(wi, d)
            w.append(wi)
        x = tris[tid, :, 0]
        # barycentric weights: edge i is opposite vertex (i + 2) % 3
        xc = (w[1] * x[:, 0] + w[2] * x[:, 1] + w[0] * x[:, 2]) / (st * area[tid])
        lines.append(pid[hit])
        xs.append(xc[hit])
        first = sel[-1] + 1
    return np.concatenate(lines), np.concatenate(xs)


def mesh_inside(tris: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Parity of the crossings of +x rays from `points` with the triangles (a closed mesh);
    points sharing (y, z), as on a lattice, share one line's crossings."""
    points = np.asarray(points, dtype=np.float64)
    if len(points) == 0:
        return np.zeros(0, dtype=bool)
    yz, line = np.unique(points[:, 1:], axis=0, return_inverse=True)
    line = line.reshape(-1)
    lid, xc = ray_crossings(tris, yz)
    order = np.lexsort((xc, lid))
    lid, xc = lid[order], xc[order]
    end = np.searchsorted(lid, line, side="right")
    begin = np.searchsorted(lid, line, side="left")
    # crossings of the point's line at x > px: those after the insertion point within its run
    lo_x = xc.min() if len(xc) else 0.0
    span = (xc.max() - lo_x if len(xc) else 0.0) + 1.0
    composite = lid * (2.0 * span) + (xc - lo_x)
    pos = np.searchsorted(composite, line * (2.0 * span) + (points[:, 0] - lo_x), side="right")
    count = end - np.clip(pos, begin, end)
    return count % 2 == 1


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
        best = np.minimum(best, np.hypot(px - u * ex, py - u * ey))
        crosses = (ay > p[:, 1]) != (by > p[:, 1])
        with np.errstate(divide="ignore", invalid="ignore"):
            xc = ax + (p[:, 1] - ay) * ex / (by - ay)
        inside ^= crosses & (xc > p[:, 0])
    return np.where(inside, -best, best)


# --------------------------------------------------------------------------- distances
def point_triangle_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray):
    """|p - closest point of triangle abc| for arrays of pairs (Ericson, Real-Time Collision
    Detection, 5.1.5), every Voronoi region by masks."""
    def dot(u, v):
        return np.einsum("ij,ij->i", u, v)

    ab, ac, ap, bp, cp = b - a, c - a, p - a, p - b, p - c
    d1, d2, d3, d4, d5, d6 = dot(ab, ap), dot(ac, ap), dot(ab, bp), dot(ac, bp), dot(ab, cp), \
        dot(ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        q = a + ab * (vb / denom)[:, None] + ac * (vc / denom)[:, None]
        cases = [  # later entries win: Ericson's order reversed
            ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0),
             lambda: b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)))[:, None]),
            ((vb <= 0) & (d2 >= 0) & (d6 <= 0), lambda: a + ac * (d2 / (d2 - d6))[:, None]),
            ((d6 >= 0) & (d5 <= d6), lambda: c),
            ((vc <= 0) & (d1 >= 0) & (d3 <= 0), lambda: a + ab * (d1 / (d1 - d3))[:, None]),
            ((d3 >= 0) & (d4 <= d3), lambda: b),
            ((d1 <= 0) & (d2 <= 0), lambda: a),
        ]
        for mask, point in cases:
            if mask.any():
                q = np.where(mask[:, None], point(), q)
    return np.linalg.norm(p - q, axis=1)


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
        dist = _mesh_distance(solid.triangles, spec)
        d = np.where(mesh_inside(solid.triangles, pts), -dist, dist)
    else:
        d = solid.signed_distance(pts)
    d = np.clip(d, -spec.reach, spec.reach).reshape(spec.shape)
    grad = np.stack(np.gradient(d, spec.cell), axis=-1).reshape(-1, len(spec.shape))
    norm = np.linalg.norm(grad, axis=1, keepdims=True)
    grad = np.where(norm > 1e-9, grad / np.maximum(norm, 1e-30), 0.0)
    return spec, np.column_stack([d.reshape(-1), grad]).astype(np.float32)


def _mesh_distance(tris: np.ndarray, spec: GridSpec) -> np.ndarray:
    """Unsigned distance of every grid point to the triangles, exact up to spec.reach (+inf
    beyond where nothing reached): seeds on the grid points of each triangle's bounds, then
    each improved point offers its nearest triangle to its 6 neighbours until none improves
    (measured on a 5,120-triangle sphere: within 0.05 spacings of the exact distance)."""
    shape = np.array(spec.shape)
    origin = np.array(spec.origin)
    lo = np.floor((tris.min(axis=1) - origin) / spec.cell).astype(np.int64)
    hi = np.ceil((tris.max(axis=1) - origin) / spec.cell).astype(np.int64)
    lo, hi = np.clip(lo, 0, shape - 1), np.clip(hi, 0, shape - 1)
    ext = hi - lo + 1
    counts = ext.prod(axis=1)
    tri = np.repeat(np.arange(len(tris)), counts)
    local = np.arange(len(tri)) - np.repeat(np.cumsum(counts) - counts, counts)
    ex = np.repeat(ext, counts, axis=0)
    ijk = np.repeat(lo, counts, axis=0) + np.stack(
        [local % ex[:, 0], (local // ex[:, 0]) % ex[:, 1], local // (ex[:, 0] * ex[:, 1])], axis=1)
    flat = np.ravel_multi_index(ijk.T, spec.shape)
    best = np.full(spec.points, np.inf)
    nearest = np.full(spec.points, -1, dtype=np.int64)
    _offer(best, nearest, flat, tri, tris, spec)
    grid_ijk = np.stack(np.unravel_index(np.arange(spec.points), spec.shape), axis=1)
    active = np.flatnonzero(nearest >= 0)
    steps = [o for o in itertools.product((-1, 0, 1), repeat=3) if sum(map(abs, o)) == 1]
    for _ in range(int(math.ceil(math.sqrt(3.0) * spec.reach / spec.cell)) + 2):
        if len(active) == 0:
            break
        cand_pt, cand_tri = [], []
        for o in steps:
            nb = grid_ijk[active] + np.array(o)
            ok = ((nb >= 0) & (nb < shape)).all(axis=1)
            idx = np.ravel_multi_index(nb[ok].T, spec.shape)
            t = nearest[active[ok]]
            new = nearest[idx] != t
            cand_pt.append(idx[new])
            cand_tri.append(t[new])
        cand_pt, cand_tri = np.concatenate(cand_pt), np.concatenate(cand_tri)
        before = best.copy()
        _offer(best, nearest, cand_pt, cand_tri, tris, spec)
        active = np.flatnonzero((best < before) & (best <= spec.reach + 2 * spec.cell))
    return best


def _offer(best, nearest, flat, tri, tris, spec, chunk: int = 250_000) -> None:
    """best[p] = min(best[p], dist(p, triangle)), remembering the triangle (ties: lower id);
    a triangle whose bounding sphere is no nearer than best[p] is not evaluated."""
    centre = tris.mean(axis=1)
    radius = np.linalg.norm(tris - centre[:, None], axis=2).max(axis=1)
    for s in range(0, len(flat), chunk):
        f, t = flat[s:s + chunk], tri[s:s + chunk]
        p = np.array(spec.origin) + spec.cell * np.stack(np.unravel_index(f, spec.shape), axis=1)
        near = np.linalg.norm(p - centre[t], axis=1) - radius[t] < best[f]
        f, t, p = f[near], t[near], p[near]
        d = point_triangle_distance(p, tris[t, 0], tris[t, 1], tris[t, 2])
        order = np.lexsort((t, d, f))  # per point: the smallest distance, then the lowest id
        f, t, d = f[order], t[order], d[order]
        first = np.ones(len(f), dtype=bool)
        first[1:] = f[1:] != f[:-1]
        f, t, d = f[first], t[first], d[first]
        better = d < best[f]
        best[f[better]] = d[better]
        nearest[f[better]] = t[better]


# --------------------------------------------------------------------------- output
def surface_ply(solid: Solid, segments: int = 48) -> bytes:
    """The solid's surface as a binary PLY mesh in world coordinates (2D: the outline extruded
    by +-0.5 in z, sides only), for Houdini or Blender to show next to the fluid."""
    import trimesh

    if solid.kind == "mesh":
        mesh = trimesh.Trimesh(solid.triangles.reshape(-1, 3),
                               np.arange(3 * len(solid.triangles)).reshape(-1, 3), process=True)
    elif solid.dim == 3 and solid.kind == "box":
        box = trimesh.creation.box(extents=2 * solid.half)
        v = (box.vertices + solid.centre) @ solid.rot.T + solid.translate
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
        return local @ solid.rot.T + solid.translate
    a = np.linspace(0.0, 2.0 * math.pi, segments, endpoint=False)
    return solid.centre + solid.half[0] * np.column_stack([np.cos(a), np.sin(a)])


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
        motion = (f", moving along {len(o.keyframes)} keyframes"
                  + (" (repeating)" if o.repeat else "") if o.moving else ", static")
        box = "[" + ", ".join(f"{x:g}" for x in solid.lo) + "] .. [" + \
            ", ".join(f"{x:g}" for x in solid.hi) + "] m"
        lines.append(f"obstacle:    {o.name}: {what}, bounds {box}{motion}; distance grid "
                     f"{'x'.join(map(str, spec.shape))} ({sdf_bytes(spec) / 2**20:.1f} MiB)")
    return lines
