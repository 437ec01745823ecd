"""Seeding: fluid blocks -> particle positions on one regular lattice, with an exact count.

A requested count is shared among the blocks by volume (largest remainder). One spacing serves all
blocks: the largest spacing d <= (V/N)^(1/dim) at which every block's lattice holds at least its
share. Each block's lattice starts half a spacing inside its min corner (where the mirrored wall
lattice would continue it) and is ordered layer by layer along y (then x, then z), so the surplus
dropped from the end is the top of the block, a free surface.

A shaped block (sphere, circle, polygon, mesh) takes the points of the scene's lattice (anchored
half a spacing inside the domain's min corner) inside its shape; it needs `fluid.spacing`.
Lattice points inside an obstacle are not seeded (counted in `Layout.removed`); with
`fluid.particles` that would break the exact count, so it is refused there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..errors import SceneError

if TYPE_CHECKING:  # annotations only: geometry sits below the scene package
    from ..scene.schema import Scene

MAX_PARTICLES = 200_000_000


@dataclass(frozen=True)
class Layout:
    spacing: float
    counts: tuple[int, ...]  # particles per block after dropping the surplus
    lattice: tuple[tuple[int, ...], ...]  # lattice points per axis, per block (bounds)
    removed: int = 0  # lattice points not seeded because they lie inside an obstacle

    @property
    def particles(self) -> int:
        return sum(self.counts)


def _cells(size: tuple[float, ...], d: float) -> tuple[int, ...]:
    # The 1e-9 forgives round-off when a block is an exact multiple of the spacing.
    return tuple(max(int(math.floor(s / d + 1e-9)), 0) for s in size)


def plan_layout(scene: Scene) -> Layout:
    """Counts only, no arrays, for plain boxes: cheap enough to refuse a scene whose count would
    not fit. Shaped blocks and obstacles need the points themselves (inside tests)."""
    blocks = scene.fluid.blocks
    shaped = [i for i, b in enumerate(blocks) if b.shape is not None]
    if scene.fluid.spacing is not None:
        d = scene.fluid.spacing
        if shaped or scene.obstacles or scene.bodies:
            return _shaped_layout(scene, d)
        lattice = tuple(_cells(b.size, d) for b in blocks)
        return Layout(d, tuple(math.prod(n) for n in lattice), lattice)
    if shaped:
        kind = blocks[shaped[0]].shape.kind
        raise SceneError(scene.source, "fluid.particles", f"a {kind} block (fluid.block"
                         f"[{shaped[0]}]) is filled on the lattice; give fluid.spacing instead")

    n_total = scene.fluid.particles
    volumes = [b.volume for b in blocks]
    exact = [n_total * v / sum(volumes) for v in volumes]
    shares = [int(math.floor(x)) for x in exact]
    by_remainder = sorted(range(len(blocks)), key=lambda i: (-(exact[i] - shares[i]), i))
    for i in by_remainder[: n_total - sum(shares)]:
        shares[i] += 1

    d = (sum(volumes) / n_total) ** (1.0 / scene.dim)
    for _ in range(100_000):
        lattice = [_cells(b.size, d) for b in blocks]
        if all(math.prod(n) >= s for n, s in zip(lattice, shares)):
            break
        # Shrink to the next spacing at which some block gains a lattice line.
        d = max(s / (n + 1) for b, n in zip(blocks, lattice) for s, n in zip(b.size, n))
        d *= 1.0 - 1e-12
    layout = Layout(d, tuple(shares), tuple(tuple(n) for n in lattice))
    if scene.obstacles:
        removed = sum(len(p) - len(kept) for p, kept in _block_points(scene, layout))
        if removed:
            raise SceneError(scene.source, "fluid.particles", f"{removed} lattice points lie "
                             f"inside obstacles, so the count cannot be exact; give "
                             f"fluid.spacing instead")
    return layout


def _shaped_layout(scene: Scene, d: float) -> Layout:
    lattice = tuple(_cells(b.size, d) for b in scene.fluid.blocks)
    plain = Layout(d, tuple(math.prod(n) for n in lattice), lattice)
    counts, removed = [], 0
    for i, (pts, kept) in enumerate(_block_points(scene, plain)):
        b = scene.fluid.blocks[i]
        if b.shape is not None and len(pts) == 0:
            raise SceneError(scene.source, f"fluid.block[{i}].{b.shape.kind}",
                             f"the shape holds no lattice point at spacing {d:g} m; use a "
                             f"smaller spacing or a larger shape")
        counts.append(len(kept))
        removed += len(pts) - len(kept)
    return Layout(d, tuple(counts), lattice, removed)


def _lattice(lo, n, d: float, dim: int) -> np.ndarray:
    """Points lo + d (0.5 + k), ordered y slowest (then x, then z)."""
    order = [1, 0, 2][:dim]
    axes = [lo[a] + d * (0.5 + np.arange(n[a])) for a in range(dim)]
    grids = np.meshgrid(*[axes[a] for a in order], indexing="ij")
    pts = np.empty((math.prod(n), dim))
    for k, a in enumerate(order):
        pts[:, a] = grids[k].ravel()
    return pts


def _block_points(scene: Scene, layout: Layout):
    """Per block: (its lattice points, those outside every obstacle), before any truncation."""
    from .solids import build_solid

    dim, d = scene.dim, layout.spacing
    obstacles = [build_solid(o.shape, dim, scene.source, f"obstacle[{k}]")
                 for k, o in enumerate(scene.obstacles)]
    bodies = [build_solid(b.shape, dim, scene.source, f"body[{k}]")
              for k, b in enumerate(scene.bodies)]
    for i, (block, n) in enumerate(zip(scene.fluid.blocks, layout.lattice)):
        if block.shape is None:
            pts = _lattice(block.min, n, d, dim)
        else:
            lo = scene.domain.min
            first = [max(int(math.ceil((block.min[a] - lo[a]) / d - 0.5 - 1e-9)), 0)
                     for a in range(dim)]
            last = [int(math.floor((block.max[a] - lo[a]) / d - 0.5 + 1e-9)) for a in range(dim)]
            counts = [max(b - a + 1, 0) for a, b in zip(first, last)]
            pts = _lattice([lo[a] + d * first[a] for a in range(dim)], counts, d, dim)
            solid = build_solid(block.shape, dim, scene.source, f"fluid.block[{i}]")
            pts = pts[solid.inside(pts)] if len(pts) else pts
        keep = np.ones(len(pts), dtype=bool)
        for solid in obstacles:
            if len(pts):
                keep &= ~solid.inside(pts)
        for solid in bodies:  # nor within half a spacing of a body (issue 25): the boundary
            if len(pts):  # keeps particles there, and projecting them out would compress
                keep &= ~(solid.inside(pts) if solid.kind == "mesh" else
                          solid.signed_distance(pts) < 0.5 * d * (1.0 - 1e-6))
        yield pts, pts[keep]


def seed_positions(scene: Scene, layout: Layout) -> tuple[np.ndarray, np.ndarray]:
    """Positions (N, dim) and initial velocities (N, dim), float64, in a fixed order."""
    dim, d = scene.dim, layout.spacing
    positions, velocities = [], []
    shaped = scene.obstacles or scene.bodies or any(b.shape is not None for b in scene.fluid.blocks)
    points = ([kept for _, kept in _block_points(scene, layout)] if shaped else
              [_lattice(b.min, n, d, dim) for b, n in zip(scene.fluid.blocks, layout.lattice)])
    for block, pts, count in zip(scene.fluid.blocks, points, layout.counts):
        # y slowest, so the last points are the top layer
        positions.append(pts[:count])
        velocities.append(np.tile(np.asarray(block.velocity, dtype=np.float64), (count, 1)))
    if not positions:  # emitters only: the run starts with no fluid
        return np.zeros((0, dim)), np.zeros((0, dim))
    pos = np.concatenate(positions)
    if scene.fluid.jitter > 0:
        pos += scene.fluid.jitter * d * jitter_unit(scene.scene.seed, pos.shape)
    return pos, np.concatenate(velocities)


def jitter_unit(seed: int, shape: tuple[int, ...]) -> np.ndarray:
    """Uniform in [-1, 1), from a counter-based hash of (seed, element index): no RNG state."""
    idx = np.arange(math.prod(shape), dtype=np.uint64)
    x = (idx * np.uint64(0x9E3779B97F4A7C15)) ^ np.uint64(seed * 0xBF58476D1CE4E5B9 % 2**64)
    for mul in (0xBF58476D1CE4E5B9, 0x94D049BB133111EB):  # splitmix64 finaliser
        x ^= x >> np.uint64(30 if mul == 0xBF58476D1CE4E5B9 else 27)
        x *= np.uint64(mul)
    x ^= x >> np.uint64(31)
    return ((x >> np.uint64(11)).astype(np.float64) / 2.0**53 * 2.0 - 1.0).reshape(shape)
