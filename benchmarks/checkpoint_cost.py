"""Seconds per checkpoint at 100k particles, and the cost of the deterministic cell sort.

    .venv/bin/python benchmarks/checkpoint_cost.py [--particles 100000] [--repeats 7] [--threads N]

A 3D dam-break block of exactly --particles particles is simulated for a few substeps (so the
internal order is cell-sorted, as in a real run), then a checkpoint is taken --repeats times
into a temporary folder next to the working directory (the same disk a run would write to).
Reported: median seconds for the snapshot (device -> NumPy), for the write (np.savez + fsync +
rename) and for load + restore, and the file size.

Then the determinism cost: the counting sort's serialized prefix sum and stable scatter, timed
against a parallel atomic-append scatter written here for comparison only (what the Taichi
example does; it orders particles by thread timing), and against one whole substep.
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

SCENE = """
[scene]
name = "checkpoint_cost"
dimension = 3
frames = 1
fps = 50
[domain]
min = [0.0, 0.0, 0.0]
max = [2.0, 1.5, 1.0]
[fluid]
particles = {n}
[[fluid.block]]
min = [0.0, 0.0, 0.0]
max = [0.8, 0.8, 1.0]
[solver]
substeps = 10
iterations = 5
[pusher]
wall = "x+"
oscillate = {{ amplitude = 0.2, period = 2.0 }}
"""


def median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--particles", type=int, default=100_000)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--substeps", type=int, default=4, help="substeps before checkpointing")
    ap.add_argument("--threads", type=int, default=None)
    args = ap.parse_args()

    from pbf_cli import __version__
    from pbf_cli.io.checkpoint import list_checkpoints, load_checkpoint, save_checkpoint
    from pbf_cli.scene.parse import parse_scene
    from pbf_cli.sim.backend import init_taichi
    from pbf_cli.sim.runner import Simulation

    init_taichi("cpu", args.threads)
    import taichi as ti

    scene = parse_scene(SCENE.format(n=args.particles), "<checkpoint_cost>")
    t0 = time.perf_counter()
    sim = Simulation(scene)
    dt = sim.frame_dt / scene.solver.substeps
    for _ in range(args.substeps):
        sim.solver.step(dt, scene.solver.iterations)
    ti.sync()
    print(f"{sim.n} particles (3D), set-up and {args.substeps} substeps incl. compile: "
          f"{time.perf_counter() - t0:.1f} s")

    digest = scene.physics_hash()
    work = Path(tempfile.mkdtemp(prefix=".checkpoint_cost_", dir=Path.cwd()))
    try:
        t_snap = median_time(sim.snapshot, args.repeats)
        snap = sim.snapshot()
        t_write = median_time(lambda: save_checkpoint(work, snap, digest, __version__),
                              args.repeats)
        t_total = median_time(lambda: save_checkpoint(work, sim.snapshot(), digest, __version__),
                              args.repeats)
        path = list_checkpoints(work)[0][1]
        size = path.stat().st_size
        t_load = median_time(lambda: sim.restore(load_checkpoint(path).state), args.repeats)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print(f"checkpoint, median of {args.repeats}: {t_total:.4f} s per checkpoint "
          f"(snapshot {t_snap:.4f} s + write/fsync/rename {t_write:.4f} s), "
          f"{size / 2**20:.2f} MiB; load + restore {t_load:.4f} s")

    # ---------------------------------------------------------------- determinism cost
    grid, n = sim.solver.grid, sim.n
    order = ti.field(ti.i32, n)
    cursor = ti.field(ti.i32, grid.table_size)

    @ti.kernel
    def atomic_scatter():
        for k in range(grid.table_size):
            cursor[k] = grid.table_start[k]
            grid.table_count[k] = 0  # as the serial sort leaves them
        for i in range(n):
            slot = ti.atomic_add(cursor[grid.keys[i]], 1)
            order[slot] = i

    def serial_sort():
        grid.count_cell_keys(sim.solver.positions)
        grid.sort_into_cells()
        ti.sync()

    def parallel_scatter():
        grid.count_cell_keys(sim.solver.positions)
        atomic_scatter()
        ti.sync()

    def substep():
        sim.solver.step(dt, scene.solver.iterations)
        ti.sync()

    serial_sort()
    parallel_scatter()
    reps = max(args.repeats, 5)
    t_serial = median_time(serial_sort, reps)
    t_parallel = median_time(parallel_scatter, reps)
    t_step = median_time(substep, 3)
    print(f"deterministic cell sort (counts, serial prefix sum + stable scatter): "
          f"{t_serial * 1e3:.2f} ms; counts and a parallel atomic scatter "
          f"(not deterministic, no prefix sum): "
          f"{t_parallel * 1e3:.2f} ms; one substep ({scene.solver.iterations} iterations): "
          f"{t_step * 1e3:.1f} ms -> determinism costs "
          f"{(t_serial - t_parallel) / t_step * 100:.1f} % of a substep")


if __name__ == "__main__":
    main()
