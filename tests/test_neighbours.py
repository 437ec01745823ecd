"""Neighbour search (uniform grid, counting sort, linear or hashed cell keys) equals brute force,
including dense clumps that overflow the first neighbour-list capacity."""

import numpy as np
import pytest

H = 0.05
INITIAL_CAPACITY = 8  # far below a clump's neighbour count: the lists must grow


def _points(dim, huge, seed):
    """Random points plus dense clumps, coincident points and points on the domain faces."""
    rng = np.random.default_rng(seed)
    if huge:  # a 100 m box: clusters far apart, a hashed cell key
        extent = np.full(dim, 100.0)
        centres = rng.uniform(1.0, 99.0, size=(6, dim))
        centres[0] = 50.0  # a cluster right on many cell boundaries (50 m = 1000 h)
        parts = [c + rng.uniform(-0.25, 0.25, size=(250, dim)) for c in centres]
    else:  # a small box, a few particles per cell, few enough cells for linear keys
        extent = np.full(dim, 1.0 if dim == 2 else 0.6)
        parts = [rng.uniform(0.0, 1.0, size=(1200 if dim == 2 else 1500, dim)) * extent]
    centre = parts[0][0]
    parts.append(centre + rng.normal(scale=0.1 * H, size=(150, dim)))  # a clump: > 100 per cell
    parts.append(np.tile(centre + 0.3 * H, (12, 1)))  # exactly coincident particles
    face = rng.uniform(0.0, 1.0, size=(40, dim)) * extent
    face[:20, 0] = 0.0
    face[20:, 0] = extent[0]  # on the upper face: the last cell, not one past it
    parts.append(face)
    pts = np.clip(np.concatenate(parts), 0.0, extent)
    # A few past the faces, near one another: cell_of clamps them into the edge cells.
    outside = rng.uniform(0.0, 1.0, size=(30, dim)) * extent
    outside[:15, -1] = extent[-1] + rng.uniform(0.0, 1.0 * H, 15)
    outside[15:, 0] = -rng.uniform(0.8 * H, 1.0 * H, 15)
    outside[15:, 1:] = outside[15, 1:] + rng.uniform(-0.5 * H, 0.5 * H, (15, dim - 1))
    return np.concatenate([pts, outside]).astype(np.float32), extent


def _brute_force(pts):
    """Per particle: the set of j != i with |x_i - x_j| < h, and the set too close to h to call."""
    x = pts.astype(np.float64)
    d2 = ((x[:, None, :] - x[None, :, :]) ** 2).sum(axis=2)
    np.fill_diagonal(d2, np.inf)
    near = d2 < H * H
    tie = np.abs(d2 - H * H) < 1e-5 * H * H
    return near, tie


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("huge", [False, True], ids=["dense-keys", "hashed-100m"])
def test_neighbours_equal_brute_force(taichi_cpu, dim, huge):
    import taichi as ti

    from pbf_cli.solver.grid import NeighbourGrid

    pts, extent = _points(dim, huge, seed=dim + 10 * huge)
    n = len(pts)
    grid = NeighbourGrid(dim, n, H, [0.0] * dim, extent.tolist(), capacity=INITIAL_CAPACITY)
    assert grid.dense is (not huge)
    if huge:
        assert grid.table_size <= 4 * n  # memory follows the particle count, not the domain

    positions = ti.Vector.field(dim, ti.f32, n)
    positions.from_numpy(pts)
    ids = np.arange(n)  # ids[slot] = original index of the particle now in that slot

    def gather(order):
        nonlocal ids
        o = order.to_numpy()
        assert sorted(o.tolist()) == list(range(n))  # a permutation
        ids = ids[o]
        positions.from_numpy(pts[ids])

    grid.build(positions, gather)
    assert grid.capacity > INITIAL_CAPACITY  # the clump overflowed and the lists grew

    # Counting sort: the slots of one cell key are contiguous.
    keys = grid.sorted_keys.to_numpy()
    assert (np.diff(keys) >= 0).all()
    if huge:  # hashing folds cells together: check the collision path is exercised
        cells = np.clip(np.floor(pts[ids] / H), 0, np.ceil(extent / H) - 1).astype(np.int64)
        distinct_cells = len(np.unique(np.column_stack([keys, cells]), axis=0))
        assert distinct_cells > len(np.unique(keys))

    near, tie = _brute_force(pts)
    count = grid.neighbour_count.to_numpy()
    lists = grid.neighbours.to_numpy().reshape(n, grid.capacity)
    assert count.max() == near.sum(axis=1).max() or tie.any()
    assert count.max() > 100  # the clump
    mismatches = []
    for slot in range(n):
        i = ids[slot]
        found = ids[lists[slot, :count[slot]]]
        assert len(set(found.tolist())) == count[slot], "a neighbour listed twice"
        expected = set(np.flatnonzero(near[i]).tolist())
        undecided = set(np.flatnonzero(tie[i]).tolist())
        got = set(found.tolist())
        if (got ^ expected) - undecided:
            mismatches.append((i, sorted(expected - got)[:5], sorted(got - expected)[:5]))
    assert not mismatches, mismatches[:5]


def test_rebuild_after_motion_is_still_exact(taichi_cpu):
    """A second build (particles moved, state already sorted once) lists the new neighbours."""
    import taichi as ti

    from pbf_cli.solver.grid import NeighbourGrid

    dim = 2
    pts, extent = _points(dim, False, seed=3)
    n = len(pts)
    grid = NeighbourGrid(dim, n, H, [0.0] * dim, extent.tolist(), capacity=INITIAL_CAPACITY)
    positions = ti.Vector.field(dim, ti.f32, n)
    current = {"pts": pts, "ids": np.arange(n)}

    def gather(order):
        o = order.to_numpy()
        current["ids"] = current["ids"][o]
        current["pts"] = current["pts"][o]
        positions.from_numpy(current["pts"])

    positions.from_numpy(pts)
    grid.build(positions, gather)
    rng = np.random.default_rng(7)
    moved = np.clip(current["pts"] + rng.normal(scale=0.5 * H, size=current["pts"].shape),
                    0.0, 1.0).astype(np.float32)
    current["pts"] = moved
    positions.from_numpy(moved)
    grid.build(positions, gather)

    near, tie = _brute_force(current["pts"])
    count = grid.neighbour_count.to_numpy()
    lists = grid.neighbours.to_numpy().reshape(n, grid.capacity)
    for i in range(n):
        got = set(lists[i, :count[i]].tolist())
        expected = set(np.flatnonzero(near[i]).tolist())
        assert not ((got ^ expected) - set(np.flatnonzero(tie[i]).tolist())), i
