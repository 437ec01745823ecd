"""What a dispatch costs, and the paired cost of the parts this release cut dispatches from.

    .venv/bin/python benchmarks/dispatch_cost.py [--frame 25] [--calls 40]

1. Kernels of one and of six parallel loops over 2,000 elements: the launch and each loop's
   dispatch and barrier (on one thread and on all).
2. The coarse solve on the state of frame F of the headline scene (`dam_break_3d`, default
   mode), in one thread and one launch (`coarse.serial`, what the solver runs for a grid of few
   fluid cells) against the parallel sweeps (five launches of six sweeps), alternated on the
   same sources; the two give the same bits (tests/test_coarse.py).
3. Reordering four particle fields by a permutation in eight loops (one gather and one copy per
   field, the earlier code) against two (solver/pbf.py `reorder_by_cell`), alternated.
Prints medians.
"""


import argparse
import dataclasses
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def median_ms(fn, calls: int, sync) -> float:
    times = []
    for _ in range(calls):
        sync()
        t = time.perf_counter()
        fn()
        sync()
        times.append(time.perf_counter() - t)
    return statistics.median(times) * 1e3


def dispatch(threads: int | None, calls: int) -> None:
    import taichi as ti

    from pbf_cli.sim.backend import init_taichi

    init_taichi("cpu", threads)
    a, b = ti.field(ti.f32, 2000), ti.field(ti.f32, 2000)

    @ti.kernel
    def one_loop():
        for i in a:
            a[i] += 1.0

    @ti.kernel
    def six_loops():
        for _ in ti.static(range(3)):
            for i in a:
                b[i] += a[i]
            for i in a:
                a[i] += b[i]

    for fn in (one_loop, six_loops):
        fn()
    one = median_ms(one_loop, calls, ti.sync) * 1e3
    six = median_ms(six_loops, calls, ti.sync) * 1e3
    print(f"threads {threads or 'all'}: a one-loop kernel {one:.0f} us, six loops {six:.0f} us")


def paired(frame: int, calls: int) -> None:
    import taichi as ti

    from pbf_cli.scene.parse import parse_scene
    from pbf_cli.sim.backend import init_taichi
    from pbf_cli.sim.runner import Simulation

    init_taichi("cpu", None)
    path = ROOT / "configs" / "dam_break_3d.toml"
    text = "\n".join(line for line in path.read_text().splitlines()
                     if not line.strip().startswith(("iterations", "substeps")))
    scene = parse_scene(text, str(path))
    sim = Simulation(dataclasses.replace(scene, solver=dataclasses.replace(scene.solver,
                                                                            guard=False)))
    for _ in range(frame):
        sim.advance_frame()
    s, coarse = sim.solver, sim.solver.coarse
    coarse.splat(s.positions, s.density_ratio)
    times = {True: [], False: []}
    for _ in range(calls):
        for serial in (True, False):
            coarse.serial = serial
            coarse.classify(0.0)
            times[serial].append(median_ms(coarse.solve, 1, ti.sync))
    coarse.serial = True
    print(f"coarse solve, state of frame {frame} ({coarse.n_fluid[None]} fluid cells): one "
          f"thread {statistics.median(times[True]):.3f} ms, parallel sweeps "
          f"{statistics.median(times[False]):.3f} ms")

    n, dim = s.n, s.dim
    x, p, v, s1, s2, s3 = (ti.Vector.field(dim, ti.f32, n) for _ in range(6))
    ids, scratch_ids, order = ti.field(ti.i32, n), ti.field(ti.i32, n), ti.field(ti.i32, n)
    order.from_numpy(s.grid.order.to_numpy())  # the last substep's permutation
    for f in (x, p, v):
        f.from_numpy(s.positions.to_numpy())

    @ti.func
    def gather(f: ti.template(), scratch: ti.template()):
        for k in range(n):
            scratch[k] = f[order[k]]
        for k in range(n):
            f[k] = scratch[k]

    @ti.kernel
    def eight_loops():
        gather(x, s1)
        gather(p, s1)
        gather(v, s1)
        gather(ids, scratch_ids)

    @ti.kernel
    def two_loops():
        for k in range(n):
            s1[k], s2[k], s3[k] = x[order[k]], p[order[k]], v[order[k]]
            scratch_ids[k] = ids[order[k]]
        for k in range(n):
            x[k], p[k], v[k], ids[k] = s1[k], s2[k], s3[k], scratch_ids[k]

    eight_loops()
    two_loops()
    t8, t2 = [], []
    for _ in range(calls):
        t8.append(median_ms(eight_loops, 1, ti.sync))
        t2.append(median_ms(two_loops, 1, ti.sync))
    print(f"reordering {n} particles: eight loops {statistics.median(t8):.3f} ms, two loops "
          f"{statistics.median(t2):.3f} ms")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frame", type=int, default=25)
    ap.add_argument("--calls", type=int, default=40)
    ap.add_argument("--part", choices=("all", "dispatch1", "dispatch", "paired"), default="all")
    args = ap.parse_args()
    if args.part == "all":  # each part in its own process: Taichi is initialised once per process
        for part in ("dispatch1", "dispatch", "paired"):
            subprocess.run([sys.executable, __file__, "--part", part, "--frame", str(args.frame),
                            "--calls", str(args.calls)], check=True)
    elif args.part == "dispatch1":
        dispatch(1, 4 * args.calls)
    elif args.part == "dispatch":
        dispatch(None, 4 * args.calls)
    else:
        paired(args.frame, args.calls)


if __name__ == "__main__":
    main()
