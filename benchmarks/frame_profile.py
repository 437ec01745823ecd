"""Where the time of real frames goes, in the default error-target mode.

    .venv/bin/python benchmarks/frame_profile.py [configs/dam_break_3d.toml] [--frames 1:50]

The scene's fixed-mode lines (`iterations`, `substeps`) are dropped, as in sim_second.py, so it
runs in the default mode at the headline's floor of 4 substeps per frame. Frames before A are
simulated untimed; frames A..B-1 run with a `ti.sync()` before and after every solver and grid
kernel, and the time of each is summed. Prints per kernel: ms per substep, ms per call and calls
per substep, with the substeps and iterations the frames used. (The syncs add a little to each
launch: the total is a bit above a plain run's.)
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import time
from pathlib import Path

SOLVER_KERNELS = ("predict_positions", "reorder_by_cell", "compute_lambdas",
                  "apply_position_deltas", "chebyshev_start", "update_velocities",
                  "commit_positions", "measure_max_speed_sq", "compute_densities",
                  "select_local_pass", "apply_local_deltas", "compute_local_lambdas")
GRID_KERNELS = ("count_cell_keys", "sort_into_cells", "find_neighbours")
COARSE_KERNELS = ("splat", "classify", "sweep_all", "sweep_some", "extend_into_solids",
                  "displace")  # solver/coarse.py, when on


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene", nargs="?", default="configs/dam_break_3d.toml")
    ap.add_argument("--frames", default="1:50", help="A:B, the frames timed")
    ap.add_argument("--threads", type=int, default=None)
    args = ap.parse_args()
    first, last = (int(x) for x in args.frames.split(":"))

    from pbf_cli.sim.backend import init_taichi

    init_taichi("cpu", args.threads)
    import taichi as ti

    from pbf_cli.scene.parse import parse_scene
    from pbf_cli.sim.runner import Simulation

    text = "\n".join(line for line in Path(args.scene).read_text().splitlines()
                     if not line.strip().startswith(("iterations", "substeps")))
    scene = parse_scene(text, args.scene)
    sim = Simulation(dataclasses.replace(scene, solver=dataclasses.replace(
        scene.solver, guard=False)))
    print(f"{args.scene}: {scene.solver.mode()}")
    for _ in range(first):
        sim.advance_frame()
    seconds, calls = collections.Counter(), collections.Counter()

    def timed(owner, name):
        kernel = getattr(owner, name)

        def run(*a, **k):
            # The lambda pass compiles twice: a substep's first (every denominator) and the
            # later ones (reused denominators, a density-only pair loop), timed apart.
            label = name if name != "compute_lambdas" else (
                "compute_lambdas (first)" if a[1] else "compute_lambdas (later)")
            ti.sync()
            t = time.perf_counter()
            result = kernel(*a, **k)
            ti.sync()
            seconds[label] += time.perf_counter() - t
            calls[label] += 1
            return result
        setattr(owner, name, run)

    for name in SOLVER_KERNELS:
        timed(sim.solver, name)
    for name in GRID_KERNELS:
        timed(sim.solver.grid, name)
    if sim.solver.coarse is not None:
        for name in COARSE_KERNELS:
            timed(sim.solver.coarse, name)
    substeps = iterations = 0
    t = time.perf_counter()
    for _ in range(first, last):
        step = sim.advance_frame()
        substeps += step.substeps
        iterations += step.iterations * step.substeps
    wall = time.perf_counter() - t
    print(f"frames {first}..{last - 1}: {wall:.2f} s wall, {substeps / (last - first):.1f} "
          f"substeps per frame, {iterations / substeps:.2f} iterations per substep, "
          f"{wall / substeps * 1e3:.1f} ms per substep")
    for name, s in seconds.most_common():
        print(f"  {name:26s} {s / substeps * 1e3:7.2f} ms/substep  {s / calls[name] * 1e3:6.2f} "
              f"ms/call  {calls[name] / substeps:5.2f} calls/substep")
    print(f"  {'sum':26s} {sum(seconds.values()) / substeps * 1e3:7.2f} ms/substep")


if __name__ == "__main__":
    main()
