"""Bit-identical output: the same scene gives the same bytes in another process and with any
thread count (issue 3). Tiny 2D and 3D scenes with the pusher moving and the wall jitter on.

Each test runs one job as a subprocess with --threads 1 while this process runs the same scene
with --threads 2 (the 2D test adds a second subprocess with the default thread count), then
compares every frame byte for byte and the manifests' checksums.
"""

from __future__ import annotations

import json

import pytest

from pbf_cli.io.manifest import MANIFEST
from pbf_cli.scene.parse import load_scene

from batch_helpers import frames, pbf, same_frames, spawn, write_scene
from tiny_scenes import TINY_2D, TINY_3D


def checksums(out):
    return [(e["frame"], e["sha256"]) for e in json.loads((out / MANIFEST).read_text())["frames"]]


@pytest.mark.parametrize("base, last", [(TINY_2D, 12), (TINY_3D, 6)], ids=["2d", "3d"])
def test_same_bytes_across_processes_and_thread_counts(tmp_path, base, last):
    path = write_scene(tmp_path / "scene.toml", base, **{"scene.frames": last})
    sc = load_scene(path)
    assert sc.pusher is not None and sc.solver.boundary_jitter > 0  # both sources of drift on
    runs = {"threads1": ["--threads", "1"]}
    if sc.dim == 2:
        runs["default"] = []
    procs = {name: spawn("run", path, "--out", tmp_path / name, "--quiet", *extra)
             for name, extra in runs.items()}
    r = pbf("run", path, "--out", tmp_path / "threads2", "--threads", "2", "--quiet")
    assert r.exit_code == 0, r.output
    for name, proc in procs.items():
        _, err = proc.communicate(timeout=600)
        assert proc.returncode == 0, err

    reference = tmp_path / "threads2"
    fr = frames(reference)
    assert len(fr) == last + 1
    assert len(set(fr.values())) == last + 1  # the fluid moved every frame
    for name in runs:
        assert same_frames(tmp_path / name, reference) == [], name
        assert checksums(tmp_path / name) == checksums(reference), name
        assert pbf("verify", tmp_path / name, "--against", reference).exit_code == 0


def test_cell_sort_is_the_canonical_stable_order():
    """The counting sort that fixes the neighbour order must not depend on thread timing.

    An atomic append into cells (the Taichi example's, a known drift source) gives a different
    order from run to run once a loop is long enough for two threads to interleave; at 400k
    points on 2 threads it did so in every try. The canonical order is NumPy's stable argsort
    of the cell keys."""
    import numpy as np
    import taichi as ti

    from pbf_cli.sim.backend import init_taichi
    from pbf_cli.solver.grid import NeighbourGrid

    init_taichi("cpu", threads=2)
    n = 400_000
    pts = np.random.default_rng(0).random((n, 2)).astype(np.float32)
    pts[: n // 4] *= np.float32(0.05)  # a dense clump: long runs of equal keys
    positions = ti.Vector.field(2, ti.f32, n)
    positions.from_numpy(pts)
    grid = NeighbourGrid(2, n, 0.01, [0.0, 0.0], [1.0, 1.0], capacity=1)
    for _ in range(3):
        grid.count_cell_keys(positions)
        grid.sort_into_cells()
        keys, order = grid.keys.to_numpy(), grid.order.to_numpy()
        assert np.array_equal(order, np.argsort(keys, kind="stable"))


def test_no_stateful_random_numbers_in_the_code():
    """ti.random() draws from per-thread state (a known drift source): randomness must come
    from the counter-based hashes (kernels.hash_unit, layout.jitter_unit)."""
    from pathlib import Path

    import pbf_cli

    offenders = [str(p) for p in Path(pbf_cli.__file__).parent.rglob("*.py")
                 if "ti.random(" in p.read_text() or "np.random" in p.read_text()]
    assert offenders == []
