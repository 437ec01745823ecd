"""Where a substep's time goes: each solver phase timed with ti.sync() around it.

    .venv/bin/python benchmarks/phases.py [configs/dam_break_3d.toml] [--substeps 10]

Runs one warm-up frame (kernel compilation), then times the phases of `--substeps` substeps
in the order `PBFSolver.step()` calls them, and prints milliseconds per substep for each and
the plain `step()` time for comparison.
"""

from __future__ import annotations

import argparse
import time


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene", nargs="?", default="configs/dam_break_3d.toml")
    ap.add_argument("--substeps", type=int, default=10)
    ap.add_argument("--threads", type=int, default=None)
    args = ap.parse_args()

    from pbf_cli.sim.backend import init_taichi

    init_taichi("cpu", args.threads)
    import taichi as ti

    from pbf_cli.scene.parse import load_scene
    from pbf_cli.sim.runner import Simulation

    scene = load_scene(args.scene)
    sim = Simulation(scene)
    sim.advance_frame()
    s, grid = sim.solver, sim.solver.grid
    dt = sim.frame_dt / scene.solver.substeps
    iterations = scene.solver.iterations
    totals: dict[str, float] = {}

    def timed(name, fn, *a):
        ti.sync()
        t = time.perf_counter()
        fn(*a)
        ti.sync()
        totals[name] = totals.get(name, 0.0) + time.perf_counter() - t

    for _ in range(args.substeps):
        timed("predict_positions", s.predict_positions, dt, s.tick)
        timed("count_cell_keys", grid.count_cell_keys, s.predicted)
        timed("sort_into_cells", grid.sort_into_cells)
        timed("reorder_by_cell", s.reorder_by_cell, grid.order)
        timed("find_neighbours", grid.find_neighbours, s.predicted, grid.neighbours)
        for it in range(iterations):
            timed("compute_lambdas", s.compute_lambdas, grid.neighbours, True)
            timed("apply_position_deltas", s.apply_position_deltas, grid.neighbours, s.tick,
                  it + 1, 1.0)
        timed("update_velocities", s.update_velocities, dt)
        timed("commit_positions", s.commit_positions)
        s.tick += 1
    for name, seconds in totals.items():
        print(f"{name:24s} {seconds / args.substeps * 1e3:8.2f} ms/substep")
    print(f"{'sum':24s} {sum(totals.values()) / args.substeps * 1e3:8.2f} ms/substep")
    t = time.perf_counter()
    for _ in range(args.substeps):
        s.step(dt, iterations)
    ti.sync()
    print(f"{'step()':24s} {(time.perf_counter() - t) / args.substeps * 1e3:8.2f} ms/substep")


if __name__ == "__main__":
    main()
