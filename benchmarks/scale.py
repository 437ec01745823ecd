"""Cost per particle as dam_break_3d is refined: ms per substep per particle and peak memory.

    .venv/bin/python benchmarks/scale.py [--particles 59319,250047,1000000] [--substeps 4]

Each size runs in its own process (so each peak is its own): configs/dam_break_3d.toml with
`fluid.particles` set (the layout picks the spacing; 39^3, 63^3, 100^3 fill the 1 m cube), one
substep to compile the kernels, then `--substeps` timed substeps of the scene's fixed settings
(dt 2 ms, 5 iterations: a fixed amount of work, so the sizes compare). Prints ms per substep,
ns per particle per substep, the peak resident memory (ru_maxrss) and bytes per particle: the
whole peak over n, and the growth between consecutive sizes over their difference in n (what a
particle costs, without the interpreter's and Taichi's fixed share).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import resource
import subprocess
import sys
import time


def child(particles: int, substeps: int, threads: int | None) -> None:
    from pbf_cli.backend import init_taichi

    init_taichi("cpu", threads)
    import taichi as ti

    from pbf_cli.runner import Simulation
    from pbf_cli.scene import load_scene

    scene = load_scene("configs/dam_break_3d.toml")
    scene = dataclasses.replace(scene, fluid=dataclasses.replace(scene.fluid, particles=particles))
    t0 = time.perf_counter()
    sim = Simulation(scene)
    setup = time.perf_counter() - t0
    s = scene.solver
    dt = sim.frame_dt / s.substeps
    sim.solver.step(dt, s.iterations)  # compiles
    ti.sync()
    t0 = time.perf_counter()
    for _ in range(substeps):
        sim.solver.step(dt, s.iterations)
    ti.sync()
    wall = time.perf_counter() - t0
    print(json.dumps({"particles": sim.n, "spacing": sim.layout.spacing, "setup_s": setup,
                      "ms_per_substep": 1e3 * wall / substeps,
                      "neighbour_capacity": sim.solver.grid.capacity,
                      "peak_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024}))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--particles", default="59319,250047,1000000")
    ap.add_argument("--substeps", type=int, default=4)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--child", type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child is not None:
        child(args.child, args.substeps, args.threads)
        return
    rows = []
    for n in (int(x) for x in args.particles.split(",")):
        cmd = [sys.executable, __file__, "--child", str(n), "--substeps", str(args.substeps)]
        if args.threads:
            cmd += ["--threads", str(args.threads)]
        out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
        rows.append(json.loads(out.strip().splitlines()[-1]))
        r, prev = rows[-1], rows[-2] if len(rows) > 1 else None
        marginal = ((r["peak_bytes"] - prev["peak_bytes"]) / (r["particles"] - prev["particles"])
                    if prev else float("nan"))
        print(f"{r['particles']:>9,d} particles (spacing {1e3 * r['spacing']:.2f} mm, list "
              f"capacity {r['neighbour_capacity']}): {r['ms_per_substep']:9.1f} ms/substep = "
              f"{1e6 * r['ms_per_substep'] / r['particles']:6.0f} ns per particle-substep; peak "
              f"{r['peak_bytes'] / 2**20:7.0f} MiB = {r['peak_bytes'] / r['particles']:6.0f} B "
              f"per particle (growth over the previous size {marginal:5.0f} B per particle); "
              f"setup {r['setup_s']:.1f} s", flush=True)


if __name__ == "__main__":
    main()
