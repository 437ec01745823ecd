"""Paired A/B timing of two or more checkouts of the solver in one process.

    git worktree add /tmp/pbf-old <commit>
    .venv/bin/python benchmarks/paired.py /tmp/pbf-old . [--scene configs/dam_break_3d.toml]
        [--frames 12] [--warmup 1]

This machine's speed drifts by up to 2x within minutes (hypervisor steal time, a shared L3), so
timings of separate runs cannot tell a 10 % change from noise. Here each checkout's `pbf_cli`
is imported under its own name into one process, one simulation per checkout is built from the
same scene, and frames are stepped in alternation (order flipped every frame): a drift hits
all variants alike. Prints, per variant, the median ms per substep and the median of the
per-frame ratios to the first variant, plus the compression each reached (a check that the
variants simulate the same thing).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from variants import advance, layout_module, substeps_of


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkouts", nargs="+", type=Path, help="folders holding pbf_cli/")
    ap.add_argument("--scene", default="configs/dam_break_3d.toml")
    ap.add_argument("--frames", type=int, default=12, help="timed frames per variant")
    ap.add_argument("--warmup", type=int, default=1, help="untimed frames (compilation)")
    args = ap.parse_args()

    staging = Path(tempfile.mkdtemp(prefix="pbf-paired-"))
    for k, checkout in enumerate(args.checkouts):
        shutil.copytree(checkout / "pbf_cli", staging / f"pbf_variant{k}")
    sys.path.insert(0, str(staging))

    sims = []
    for k in range(len(args.checkouts)):
        if k == 0:
            layout_module(f"pbf_variant{k}", "sim.backend", "backend").init_taichi("cpu", None)
        runner = layout_module(f"pbf_variant{k}", "sim.runner", "runner")
        scene = layout_module(f"pbf_variant{k}", "scene.parse", "scene").load_scene(args.scene)
        sim = runner.Simulation(scene)
        for _ in range(args.warmup):
            advance(sim)
        sims.append(sim)

    import taichi as ti

    ms = [[] for _ in sims]
    for frame in range(args.frames):
        order = range(len(sims)) if frame % 2 == 0 else reversed(range(len(sims)))
        for k in order:
            ti.sync()
            t = time.perf_counter()
            substeps = substeps_of(advance(sims[k]))
            ti.sync()
            ms[k].append((time.perf_counter() - t) / substeps * 1e3)
    base = np.array(ms[0])
    for k, checkout in enumerate(args.checkouts):
        sim = sims[k]
        stats = sim.frame_stats(sim.state(), None)
        print(f"{str(checkout):30s} {np.median(ms[k]):7.1f} ms/substep  "
              f"ratio {np.median(np.array(ms[k]) / base):.3f}  "
              f"mean/max compression {stats['mean_compression']:.4%} / "
              f"{stats['max_compression']:.3%}")
    shutil.rmtree(staging, ignore_errors=True)


if __name__ == "__main__":
    main()
