"""Cost per particle as dam_break_3d is refined: ms per substep per particle and peak memory.

    .venv/bin/python benchmarks/scale.py [--particles 59319,250047,1000000] [--rounds 6]
        [--timed 2] [--warmup 10]

configs/dam_break_3d.toml with `fluid.particles` set (the layout picks the spacing; 39^3, 63^3,
100^3 fill the 1 m cube), the scene's fixed settings (dt 2 ms, 5 iterations: a fixed amount of
work, so the sizes compare), the block released from rest: the 28 substeps run here (0.056 s)
drop it 1.5 cm of its 5 cm gap to the floor, so it is in free fall throughout.

Time, paired: all sizes in one process, `--warmup` untimed substeps each, then `--rounds`
rounds over the sizes (the order flipped every round), so the machine's drift hits all sizes
alike: in each, one untimed substep of the size (its working set back into the caches the other
sizes took) and `--timed` timed ones; prints each size's median ms per substep and ns per
particle-substep.
On this shared VM the speed drifts by up to 2x within minutes: with sizes timed one after the
other, each in its own process, 59k came out from 0.62x to 1.9x of 1M per particle. The warm-up
is more than the compile: the substeps right after it run up to 2x slower (presumably first
touch of memory and the allocator; not isolated), e.g. 1311 (compiling), 109, 71, 58, then
52-56 ms at 59k.

Memory: each size in its own process (so each peak is its own: ru_maxrss after one substep),
bytes per particle: the whole peak over n, and the growth between consecutive sizes over their
difference in n (what a particle costs, without the interpreter's and Taichi's fixed share).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import resource
import statistics
import subprocess
import sys
import time


def build(particles: int):
    from pbf_cli.scene.parse import load_scene
    from pbf_cli.sim.runner import Simulation

    scene = load_scene("configs/dam_break_3d.toml")
    scene = dataclasses.replace(scene, fluid=dataclasses.replace(scene.fluid, particles=particles))
    sim = Simulation(scene)
    s = scene.solver
    dt = sim.frame_dt / s.substeps
    return sim, lambda: sim.solver.step(dt, s.iterations)


def child_memory(particles: int, threads: int | None) -> None:
    from pbf_cli.sim.backend import init_taichi

    init_taichi("cpu", threads)
    sim, step = build(particles)
    step()
    print(json.dumps({"particles": sim.n, "spacing": sim.layout.spacing,
                      "neighbour_capacity": sim.solver.grid.capacity,
                      "peak_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024}))


def paired_times(sizes: list[int], rounds: int, timed: int, warmup: int,
                 threads: int | None) -> dict:
    from pbf_cli.sim.backend import init_taichi

    init_taichi("cpu", threads)
    import taichi as ti

    steps = {}
    for n in sizes:
        _, step = build(n)
        for _ in range(max(warmup, 1)):  # the first compiles
            step()
        steps[n] = step
    walls: dict[int, list[float]] = {n: [] for n in sizes}
    for k in range(rounds):
        for n in (sizes if k % 2 == 0 else reversed(sizes)):
            steps[n]()
            for _ in range(timed):
                ti.sync()
                t0 = time.perf_counter()
                steps[n]()
                ti.sync()
                walls[n].append(time.perf_counter() - t0)
    return walls


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--particles", default="59319,250047,1000000")
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--timed", type=int, default=2, help="timed substeps per size and round")
    ap.add_argument("--warmup", type=int, default=10)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--child", type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child is not None:
        child_memory(args.child, args.threads)
        return
    sizes = [int(x) for x in args.particles.split(",")]
    memory = []
    for n in sizes:
        cmd = [sys.executable, __file__, "--child", str(n)]
        if args.threads:
            cmd += ["--threads", str(args.threads)]
        out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
        memory.append(json.loads(out.strip().splitlines()[-1]))
    walls = paired_times(sizes, args.rounds, args.timed, args.warmup, args.threads)
    prev, per_particle = None, []
    for n, m in zip(sizes, memory):
        ms = 1e3 * statistics.median(walls[n])
        ns = 1e6 * ms / m["particles"]
        per_particle.append(ns)
        peak = m["peak_bytes"]
        marginal = (peak - prev[1]) / (m["particles"] - prev[0]) if prev else float("nan")
        print(f"{m['particles']:>9,d} particles (spacing {1e3 * m['spacing']:.2f} mm, list "
              f"capacity {m['neighbour_capacity']}): {ms:8.1f} ms/substep (median; "
              f"{1e3 * min(walls[n]):.1f}-{1e3 * max(walls[n]):.1f}) = {ns:5.0f} ns per "
              f"particle-substep; peak {peak / 2**20:5.0f} MiB = {peak / m['particles']:5.0f} B "
              f"per particle (growth over the previous size {marginal:4.0f} B per particle)",
              flush=True)
        prev = (m["particles"], peak)
    print(f"largest / smallest ns per particle-substep: {max(per_particle) / min(per_particle):.2f}")


if __name__ == "__main__":
    main()
