"""Rigid bodies' mass properties, support points and files (issue 25), from their solids.

A body's solid is built like an obstacle's (solids.build_solid) at its pose at t = 0. From it:
the volume, the centre of mass and the inertia tensor about it (world axes at t = 0), exact for
the primitives and by the divergence theorem over the closed mesh's tetrahedra (Mirtich 1996's
result, as trimesh's `mass_properties` computes it); the points whose contact with a wall or
an obstacle is tested (corners, a sphere's centre with its radius as pad, a mesh's hull
vertices); and the body's surface in its own frame (centre of mass at the origin, axes at
t = 0), which the output writes once. Sums are math.fsum (correctly rounded) and products are
elementwise IEEE operations, so the numbers are the same on every CPU (docs/portability.md).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from .exact import apply
from .solids import Solid

# A body must be at least this many particle spacings across on every axis: thinner, the
# mirrored-lattice boundary (a kernel radius deep) cannot tell its two faces apart.
MIN_SIZE_SPACINGS = 2.0


@dataclass(frozen=True)
class MassProperties:
    volume: float  # [m^3] (2D: m^2, a slab 1 m deep)
    centre: tuple[float, ...]  # centre of mass, world, t = 0 [m]
    inertia: tuple[tuple[float, ...], ...]  # per unit density, about the centre, world axes
    # (3D: 3x3 [m^5]; 2D: ((Izz,),) [m^4])


def _fsum(a) -> float:
    return math.fsum(np.asarray(a, dtype=np.float64).ravel().tolist())


def _rotate_tensor(r: np.ndarray, local: np.ndarray) -> np.ndarray:
    """R I R^T with elementwise products and fsum (no BLAS)."""
    d = len(r)
    out = np.zeros((d, d))
    for i in range(d):
        for j in range(d):
            out[i, j] = math.fsum(r[i, a] * local[a, b] * r[j, b]
                                  for a in range(d) for b in range(d))
    return out


def mass_properties(solid: Solid) -> MassProperties:
    """Volume, centre and unit-density inertia of a solid (the body's shape at t = 0)."""
    dim = solid.dim
    if solid.kind == "sphere":
        r = float(solid.half[0])
        if dim == 3:
            vol = 4.0 / 3.0 * math.pi * r ** 3
            i = 0.4 * vol * r * r
            inertia = ((i, 0.0, 0.0), (0.0, i, 0.0), (0.0, 0.0, i))
        else:
            vol = math.pi * r * r
            inertia = ((0.5 * vol * r * r,),)
        return MassProperties(vol, tuple(float(x) for x in solid.centre), inertia)
    if solid.kind == "box":
        e = 2.0 * np.asarray(solid.half, dtype=np.float64)  # edge lengths (local axes)
        vol = float(math.prod(e))
        centre = apply(np.asarray(solid.centre)[None, :], solid.rot)[0] + solid.translate
        if dim == 2:
            inertia = ((vol * (e[0] ** 2 + e[1] ** 2) / 12.0,),)
        else:
            local = np.diag([vol * (e[1] ** 2 + e[2] ** 2) / 12.0,
                             vol * (e[0] ** 2 + e[2] ** 2) / 12.0,
                             vol * (e[0] ** 2 + e[1] ** 2) / 12.0])
            inertia = tuple(tuple(float(x) for x in row) for row in _rotate_tensor(solid.rot, local))
        return MassProperties(vol, tuple(float(x) for x in centre), inertia)
    if solid.kind == "polygon":
        p = np.asarray(solid.polygon, dtype=np.float64)
        q = np.roll(p, -1, axis=0)
        cross = p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1]
        area2 = _fsum(cross)
        sign = 1.0 if area2 > 0 else -1.0
        area = 0.5 * abs(area2)
        cx = _fsum((p[:, 0] + q[:, 0]) * cross) / (3.0 * area2)
        cy = _fsum((p[:, 1] + q[:, 1]) * cross) / (3.0 * area2)
        # second moment about the origin, then the parallel axis theorem
        jo = sign * _fsum(cross * (p[:, 0] ** 2 + p[:, 0] * q[:, 0] + q[:, 0] ** 2 +
                                   p[:, 1] ** 2 + p[:, 1] * q[:, 1] + q[:, 1] ** 2)) / 12.0
        return MassProperties(area, (cx, cy), ((jo - area * (cx * cx + cy * cy),),))
    # a closed mesh: signed tetrahedra from the origin (divergence theorem)
    t = np.asarray(solid.triangles, dtype=np.float64)
    a, b, c = t[:, 0], t[:, 1], t[:, 2]
    det = (a[:, 0] * (b[:, 1] * c[:, 2] - b[:, 2] * c[:, 1]) -
           a[:, 1] * (b[:, 0] * c[:, 2] - b[:, 2] * c[:, 0]) +
           a[:, 2] * (b[:, 0] * c[:, 1] - b[:, 1] * c[:, 0]))
    vol = _fsum(det) / 6.0
    if vol < 0:  # inward winding
        det, vol = -det, -vol
    centre = np.array([_fsum(det * (a[:, k] + b[:, k] + c[:, k])) / 24.0 / vol
                       for k in range(3)])
    # second moments about the origin: int x_i x_j dV = sum det/120 (sum_k u_ki u_kj + s_i s_j)
    s = a + b + c
    m = np.zeros((3, 3))
    for i in range(3):
        for j in range(3):
            m[i, j] = _fsum(det * (a[:, i] * a[:, j] + b[:, i] * b[:, j] + c[:, i] * c[:, j]
                                   + s[:, i] * s[:, j])) / 120.0
    m -= vol * np.outer(centre, centre)  # about the centre (elementwise: no BLAS)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    inertia = trace * np.eye(3) - m
    return MassProperties(vol, tuple(float(x) for x in centre),
                          tuple(tuple(float(x) for x in row) for row in inertia))


def support_points(solid: Solid) -> tuple[np.ndarray, float]:
    """(points (K, dim) in world at t = 0, pad): the body lies within pad of their convex hull,
    and its contacts with a plane wall are at these points (a sphere: its centre, pad r)."""
    if solid.kind == "sphere":
        return np.asarray(solid.centre, dtype=np.float64)[None, :], float(solid.half[0])
    if solid.kind == "box":
        corners = np.array(list(itertools.product(*zip(solid.centre - solid.half,
                                                       solid.centre + solid.half))))
        return apply(corners, solid.rot) + solid.translate, 0.0
    if solid.kind == "polygon":
        return np.asarray(solid.polygon, dtype=np.float64), 0.0
    pts = np.unique(np.asarray(solid.triangles).reshape(-1, 3), axis=0)
    try:  # the hull's vertices are enough against planes (and far fewer)
        from scipy.spatial import ConvexHull

        pts = pts[np.sort(ConvexHull(pts).vertices)]
    except Exception:  # noqa: BLE001 - scipy missing or a degenerate hull: every vertex
        pass
    return pts, 0.0


def surface_samples(solid: Solid, step: float) -> np.ndarray:
    """Points on the body's surface about `step` apart (world, t = 0): what is tested against
    an obstacle's distance field (corners alone miss an edge resting on a curved obstacle)."""
    if solid.kind == "sphere":
        r, c = float(solid.half[0]), np.asarray(solid.centre)
        if solid.dim == 2:
            from .exact import sin_cos

            k = max(int(math.ceil(2 * math.pi * r / step)), 8)
            s, co = sin_cos(np.arange(k) * (2 * math.pi / k))
            return c + r * np.column_stack([co, s])
        k = max(int(math.ceil(4 * math.pi * r * r / step ** 2)), 32)
        i = np.arange(k) + 0.5
        z = 1.0 - 2.0 * i / k
        rho = np.sqrt(np.maximum(1.0 - z * z, 0.0))
        from .exact import sin_cos

        s, co = sin_cos(i * (math.pi * (3.0 - math.sqrt(5.0))))
        return c + r * np.column_stack([rho * co, rho * s, z])
    pts, _ = support_points(solid)
    if solid.kind == "box":
        lo, hi = solid.centre - solid.half, solid.centre + solid.half
        axes = [np.linspace(lo[a], hi[a], max(int(math.ceil((hi[a] - lo[a]) / step)), 1) + 1)
                for a in range(solid.dim)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, solid.dim)
        on = np.zeros(len(grid), dtype=bool)
        for a in range(solid.dim):
            on |= (grid[:, a] == lo[a]) | (grid[:, a] == hi[a])
        return apply(grid[on], solid.rot) + solid.translate
    if solid.kind == "polygon":
        p = np.asarray(solid.polygon)
        q = np.roll(p, -1, axis=0)
        out = []
        for a, b in zip(p, q):
            k = max(int(math.ceil(float(np.sqrt(((b - a) ** 2).sum())) / step)), 1)
            f = np.arange(k)[:, None] / k
            out.append(a + f * (b - a))
        return np.concatenate(out)
    return np.unique(np.asarray(solid.triangles).reshape(-1, 3), axis=0)


def body_frame_ply(solid: Solid, centre, rot0: np.ndarray) -> bytes:
    """The body's surface in its own frame: x_file = R0^T (x - c0), so that in a frame with pose
    (position c, orientation R) the body is R x_file + c (2D: the outline extruded +-0.5 m)."""
    import io

    import trimesh

    from .solids import surface_ply

    mesh = trimesh.load(io.BytesIO(surface_ply(solid)), file_type="ply", process=False)
    v = np.asarray(mesh.vertices, dtype=np.float64)
    c = np.zeros(3)
    c[:len(centre)] = centre
    r = np.eye(3)
    r[:len(rot0), :len(rot0)] = rot0
    local = apply(v - c, r.T)  # R0^T (v - c), row by row
    out = trimesh.Trimesh(local, np.asarray(mesh.faces), process=False)
    return out.export(file_type="ply", encoding="binary")
