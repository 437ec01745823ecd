"""What an emitter's growing count costs per particle: a 3D tank whose emitter doubles its
fluid, timed frame by frame (no frames written).

    .venv/bin/python benchmarks/flow_cost.py [--threads N] [--frames 24]

The tank (0.6 m cube, spacing 0.015 m) starts with a 0.15 m layer (16,000 particles); a
0.3 x 0.3 m emitter 0.1 m under the lid fires down at 1 m/s (400 particles a layer, 26,700 a
second), so the count doubles in about 0.6 s. For the first and the last third of the frames
(after a warm-up frame that compiles the kernels) it prints the median wall time per
particle-substep (fixed mode, 10 substeps x 4 iterations a frame: the same work per substep
whatever the splash) and the ratio last/first: flat means the emitter's bookkeeping costs
nothing that grows with the count beyond the particles themselves. Then the same tank without
the emitter, seeded with about the first third's count (a 0.18 m layer) and with the last
third's (0.32 m), each stepped as many frames, for reference: what the same number of particles
costs in a scene whose count never changes.
"""

from __future__ import annotations

import argparse
import statistics
import time

SCENE = """
[scene]
name = "flow_cost"
dimension = 3
frames = {frames}
fps = 30
[domain]
min = [0.0, 0.0, 0.0]
max = [0.6, 0.6, 0.6]
[fluid]
spacing = 0.015
[[fluid.block]]
min = [0.0, 0.0, 0.0]
max = [0.6, 0.15, 0.6]
[[emitter]]
rectangle = {{ centre = [0.3, 0.5, 0.3], size = [0.3, 0.3], normal = [0.0, -1.0, 0.0] }}
speed = 1.0
[solver]                 # fixed work per substep, so that substeps compare
substeps = 10
iterations = 4
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--frames", type=int, default=24)
    args = ap.parse_args()
    from pbf_cli.scene.parse import parse_scene
    from pbf_cli.sim.backend import init_taichi
    from pbf_cli.sim.runner import Simulation

    init_taichi("cpu", threads=args.threads)
    medians = measure(Simulation(parse_scene(SCENE.format(frames=args.frames))), args.frames,
                      ("first", "last"))
    print(f"last / first: {medians[1][0] / medians[0][0]:.3f} per particle-substep")
    refs = []
    for depth, name in (("0.18", "static"), ("0.32", "static")):
        static = SCENE.split("[[emitter]]")[0].replace("max = [0.6, 0.15, 0.6]",
                                                        f"max = [0.6, {depth}, 0.6]")
        static += "[solver]\nsubsteps = 10\niterations = 4\n"
        refs.append(measure(Simulation(parse_scene(static.format(frames=args.frames))),
                            args.frames, (name,))[0])
    print(f"emitter / static tank of its count: first third {medians[0][0] / refs[0][0]:.3f}, "
          f"last third {medians[1][0] / refs[1][0]:.3f}")


def measure(sim, frames: int, names) -> list:
    rows = []
    for _ in range(frames):
        n0 = sim.solver.live_n
        t0 = time.perf_counter()
        step = sim.advance_frame()
        wall = time.perf_counter() - t0
        n = 0.5 * (n0 + sim.solver.live_n)
        rows.append((n, step.substeps, step.iterations, wall))
    rows = rows[1:]  # the first frame compiles
    k = max(len(rows) // 3, 1)
    print(f"{'frames':>8} {'particles':>10} {'substeps':>8} {'iterations':>10} "
          f"{'ns/particle-substep':>20} {'ns/particle-iteration':>22}")
    medians = []
    parts = (rows[:k], rows[-k:]) if len(names) == 2 else (rows,)
    for name, part in zip(names, parts):
        per_substep = statistics.median(w / (n * s) for n, s, _, w in part) * 1e9
        per_iteration = statistics.median(w / (n * s * it) for n, s, it, w in part) * 1e9
        medians.append((per_substep, per_iteration))
        print(f"{name:>8} {statistics.median(r[0] for r in part):10.0f} "
              f"{statistics.median(r[1] for r in part):8.0f} "
              f"{statistics.median(r[2] for r in part):10.2f} {per_substep:20.1f} "
              f"{per_iteration:22.1f}")
    return medians


if __name__ == "__main__":
    main()
