"""Wall time per simulated second, paired: checkouts and solver settings side by side.

    git worktree add /tmp/pbf-aeba429 aeba429
    .venv/bin/python benchmarks/sim_second.py /tmp/pbf-aeba429 . [.:relaxation=0.1] \
        [--scene configs/dam_break_3d.toml] [--seconds 1.0] [--repeat 3]

Each VARIANT is a folder holding pbf_cli/, optionally followed by `:key=value,...` solver
overrides. Every variant simulates the same scene in its checkout's own error-target mode: the
scene's `[solver]` `iterations` and `substeps` lines are dropped, so a checkout whose defaults
are the error target (this one) runs exactly what a user who writes no `[solver]` key gets;
then the headline settings of issue 12 are laid over it (mean compression 0.1 %, at least
`--min-substeps` per frame, so dt <= 5 ms at 50 fps, and CFL 0.4 where the checkout has no CFL
default, as aeba429), then the overrides; from 0 to `--seconds`, in one process: frames
alternate between the variants (order flipped every frame), so the machine's drift hits all
alike. Older checkouts pick a frame's substeps from its start speed (`advance_frame(max_speed)`);
newer ones step by CFL substep by substep (`advance_frame()`); both are driven as their own
`pbf run` drives them.

`:determinism=portable|native` picks the mode the variant's kernels compile in (backend.py;
Taichi reads fast_math at each kernel's compilation, so it is set before each of a variant's
frames); without it, a checkout's own default (native, i.e. fast_math on, where it has none).

Prints per variant and repeat: wall seconds per simulated second (the first frame, which
compiles the kernels, is timed apart and left out), mean substeps per frame and iterations per
substep (with, in brackets, the local peak passes of the coarse correction, which move only
the particles past the peak bound and their neighbours), and the mean and max compression over
the frames (from the positions, metrics.py).
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from variants import layout_module

HEADLINE = {"max_density_error": 0.001, "max_substeps": 256}
SHOWN = ("cfl", "relaxation", "chebyshev_rho", "max_peak_error", "min_iterations",
         "reuse_denominators", "coarse_correction")
CFL_WHERE_NONE = 0.4  # aeba429 had no CFL default: the issue measured it at 0.4


def parse_variant(text: str) -> tuple[Path, dict]:
    path, _, rest = text.partition(":")
    overrides = {}
    for item in filter(None, rest.split(",")):
        key, _, value = item.partition("=")
        if key == "determinism":  # portable or native: the kernels' compile mode (backend.py)
            overrides[key] = value
            continue
        overrides[key] = (None if value == "none"
                          else float(value) if any(c in value for c in ".e") else int(value))
    return Path(path), overrides


class Variant:
    def __init__(self, k: int, checkout: Path, overrides: dict, scene_path: str, min_substeps: int):
        self.label = f"{checkout}" + (":" + ",".join(f"{a}={b}" for a, b in overrides.items())
                                      if overrides else "")
        self.runner = layout_module(f"pbf_variant{k}", "sim.runner", "runner")
        # The checkout's own determinism mode (one without any compiled with fast_math on),
        # or the override's: set before each of its frames, as its kernels compile lazily.
        overrides = dict(overrides)
        backend = layout_module(f"pbf_variant{k}", "sim.backend", "backend")
        self.determinism = overrides.pop("determinism", getattr(backend, "DETERMINISM", "native"))
        scene = layout_module(f"pbf_variant{k}", "scene.parse", "scene").load_scene(scene_path)
        headline = dict(HEADLINE)
        if scene.solver.cfl is None:
            headline["cfl"] = CFL_WHERE_NONE
        solver = dataclasses.replace(scene.solver, substeps=min_substeps,
                                     **{**headline, **overrides})
        if "guard" in {f.name for f in dataclasses.fields(solver)}:
            solver = dataclasses.replace(solver, guard=False)  # measure, never stop
        self.scene = dataclasses.replace(scene, solver=solver)
        self.old_api = "max_speed" in inspect.signature(self.runner.Simulation.advance_frame).parameters
        self.settings = ", ".join([f"determinism {self.determinism}"]
                                  + [f"{name} {getattr(solver, name)}" for name in SHOWN
                                     if hasattr(solver, name)])

    def enter(self) -> None:
        import taichi as ti

        ti.lang.impl.current_cfg().fast_math = self.determinism == "native"

    def start(self) -> None:
        self.enter()
        self.sim = self.runner.Simulation(self.scene)
        self.wall, self.substeps, self.iterations, self.mean_c, self.max_c = 0.0, [], [], [], []
        self.local = []

    def frame(self, timed: bool) -> None:
        sim = self.sim
        self.enter()
        t0 = time.perf_counter()
        if self.old_api:
            v = sim.state()["velocities"]
            speed = float(np.sqrt((v.astype(np.float64) ** 2).sum(axis=1).max(initial=0.0)))
            substeps, iterations, error = sim.advance_frame(speed)
            local = 0.0
            state = sim.state()
            stats = sim.frame_stats(state, substeps, iterations, error)
        else:
            step = sim.advance_frame()
            substeps, iterations = step.substeps, step.iterations
            local = getattr(step, "local_passes", 0.0) * substeps
            state = sim.state()
            stats = sim.frame_stats(state, step)
        if timed:
            self.wall += time.perf_counter() - t0
            self.substeps.append(substeps)
            self.iterations.append(iterations * substeps)
            self.local.append(local)
            self.mean_c.append(stats["mean_compression"])
            self.max_c.append(stats["max_compression"])

    def row(self, frames: int) -> str:
        simulated = frames * self.sim.frame_dt
        return (f"{self.label:40s} {self.wall / simulated:7.2f} s/s  "
                f"substeps/frame {statistics.mean(self.substeps):5.1f}  "
                f"iterations/substep {sum(self.iterations) / sum(self.substeps):5.2f}"
                f" (+{sum(self.local) / sum(self.substeps):4.2f} local)  "
                f"compression mean {100 * statistics.mean(self.mean_c):.3f} % "
                f"max {100 * max(self.max_c):.2f} %")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("variants", nargs="+", help="CHECKOUT[:key=value,...]")
    ap.add_argument("--scene", default="configs/dam_break_3d.toml")
    ap.add_argument("--seconds", type=float, default=1.0)
    ap.add_argument("--min-substeps", type=int, default=4)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--warmup", type=int, default=1,
                    help="untimed repeats first: kernels first used after frame 0 (local passes, "
                         "the coarse move, reused denominators) compile in them, not in a timed "
                         "frame (docs/portability.md, 'Timing a changed checkout')")
    args = ap.parse_args()

    staging = Path(tempfile.mkdtemp(prefix="pbf-sim-second-"))
    # The scene in error-target mode: its fixed-mode lines dropped (see the docstring).
    lines = Path(args.scene).read_text().splitlines()
    stripped = staging / Path(args.scene).name
    stripped.write_text("\n".join(line for line in lines
                                  if not line.strip().startswith(("iterations", "substeps"))) + "\n")
    for entry in Path(args.scene).resolve().parent.iterdir():  # meshes, relative to the scene
        if not (staging / entry.name).exists():
            (staging / entry.name).symlink_to(entry)
    parsed = [parse_variant(v) for v in args.variants]
    for k, (checkout, _) in enumerate(parsed):
        shutil.copytree(checkout / "pbf_cli", staging / f"pbf_variant{k}")
    sys.path.insert(0, str(staging))
    layout_module("pbf_variant0", "sim.backend", "backend").init_taichi("cpu", None)
    variants = [Variant(k, c, o, str(stripped), args.min_substeps) for k, (c, o) in enumerate(parsed)]
    frames = int(round(args.seconds * variants[0].scene.scene.fps))
    for repeat in range(-args.warmup, args.repeat):
        for v in variants:
            v.start()
            v.frame(timed=False)  # compiles the kernels
        for f in range(1, frames):
            for v in (variants if f % 2 else reversed(variants)):
                v.frame(timed=True)
        if repeat < 0:
            print(f"warm-up {repeat + args.warmup + 1} (untimed): frames 1..{frames - 1}",
                  flush=True)
            continue
        print(f"repeat {repeat + 1}: frames 1..{frames - 1} of {args.scene}", flush=True)
        for v in variants:
            print("  " + v.row(frames - 1), flush=True)
            print("      (" + v.settings + ")", flush=True)
    shutil.rmtree(staging, ignore_errors=True)


if __name__ == "__main__":
    main()
