"""Seeding: fluid blocks -> particle positions on one regular lattice, with an exact count.

A requested count is shared among the blocks by volume (largest remainder). One spacing serves all
blocks: the largest spacing d <= (V/N)^(1/dim) at which every block's lattice holds at least its
share. Each block's lattice starts half a spacing inside its min corner (where the mirrored wall
lattice would continue it) and is ordered layer by layer along y (then x, then z), so the surplus
dropped from the end is the top of the block, a free surface.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .scene import Scene

MAX_PARTICLES = 200_000_000


@dataclass(frozen=True)
class Layout:
    spacing: float
    counts: tuple[int, ...]  # particles per block after dropping the surplus
    lattice: tuple[tuple[int, ...], ...]  # lattice points per axis, per block

    @property
    def particles(self) -> int:
        return sum(self.counts)


def _cells(size: tuple[float, ...], d: float) -> tuple[int, ...]:
    # The 1e-9 forgives round-off when a block is an exact multiple of the spacing.
    return tuple(max(int(math.floor(s / d + 1e-9)), 0) for s in size)


def plan_layout(scene: Scene) -> Layout:
    """Counts only, no arrays: cheap enough to refuse a scene whose count would not fit."""
    blocks = scene.fluid.blocks
    if scene.fluid.spacing is not None:
        d = scene.fluid.spacing
        lattice = tuple(_cells(b.size, d) for b in blocks)
        return Layout(d, tuple(math.prod(n) for n in lattice), lattice)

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
    return Layout(d, tuple(shares), tuple(tuple(n) for n in lattice))


def seed_positions(scene: Scene, layout: Layout) -> tuple[np.ndarray, np.ndarray]:
    """Positions (N, dim) and initial velocities (N, dim), float64, in a fixed order."""
    dim, d = scene.dim, layout.spacing
    order = [1, 0, 2][:dim]  # y slowest, so the last points are the top layer
    positions, velocities = [], []
    for block, n, count in zip(scene.fluid.blocks, layout.lattice, layout.counts):
        axes = [block.min[a] + d * (0.5 + np.arange(n[a])) for a in range(dim)]
        grids = np.meshgrid(*[axes[a] for a in order], indexing="ij")
        pts = np.empty((math.prod(n), dim))
        for k, a in enumerate(order):
            pts[:, a] = grids[k].ravel()
        positions.append(pts[:count])
        velocities.append(np.tile(np.asarray(block.velocity, dtype=np.float64), (count, 1)))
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
