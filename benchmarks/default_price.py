"""The price of the default mode: a bundled scene in fixed mode against the same scene with its
fixed counts removed (the default error-target mode), frames alternated between the two.

    .venv/bin/python benchmarks/default_price.py [--seconds S] [SCENE.toml ...]

For each scene and mode: substeps per frame and iterations per substep actually used, the mean
and max compression over the frames (metrics.py, from the positions), and wall seconds per
simulated second (after a warm-up frame that compiles the kernels). Both simulations live in
one process and advance one frame each in turn, so machine noise hits them alike.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pbf_cli.scene.parse import load_scene  # noqa: E402
from pbf_cli.sim.backend import init_taichi  # noqa: E402

SCENES = ("configs/dam_break_3d.toml", "configs/paper_3d.toml")


def variants(path: str):
    """(fixed, default) versions of a scene: a bundled scene in the default mode is made fixed
    with its substeps and 4 iterations (plain Jacobi at relaxation 1, as fixed mode parses); a
    fixed one gets the error-target keys of a scene with no [solver] keys (Solver.as_error_target)."""
    sc = load_scene(ROOT / path if not Path(path).is_absolute() else path)
    s = sc.solver
    fixed = s.as_fixed(s.substeps, s.iterations if not s.error_target else 4)
    default = s if s.error_target else s.as_error_target(sc.dim, bool(sc.obstacles))
    return [("fixed", dataclasses.replace(sc, solver=fixed)),
            ("default", dataclasses.replace(sc, solver=default))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenes", nargs="*", default=list(SCENES))
    ap.add_argument("--seconds", type=float, default=1.0, help="simulated seconds per run")
    args = ap.parse_args()
    init_taichi("cpu")
    from pbf_cli.sim.runner import Simulation

    print("| scene | mode | particles | substeps / frame | iterations / substep | mean "
          "compression | max compression | wall s per simulated s |")
    print("|---|---|---|---|---|---|---|---|")
    for path in args.scenes:
        runs = []
        for mode, scene in variants(path):
            sim = Simulation(dataclasses.replace(scene, solver=dataclasses.replace(
                scene.solver, guard=False)))
            sim.advance_frame()  # warm-up: compiles the kernels; not timed
            runs.append({"mode": mode, "sim": sim, "wall": 0.0, "steps": []})
        frames = max(int(round(args.seconds * runs[0]["sim"].scene.scene.fps)) - 1, 1)
        for _ in range(frames):
            for r in runs:
                t0 = time.perf_counter()
                step = r["sim"].advance_frame()
                r["wall"] += time.perf_counter() - t0
                stats = r["sim"].frame_stats(r["sim"].state(), step)
                r["steps"].append((step.substeps, step.iterations, stats["mean_compression"],
                                   stats["max_compression"]))
        for r in runs:
            sub, its, mean_c, max_c = zip(*r["steps"])
            simulated = frames * r["sim"].frame_dt
            print(f"| {Path(path).stem} | {r['mode']} | {r['sim'].n} | "
                  f"{statistics.mean(sub):.1f} ({min(sub)}-{max(sub)}) | "
                  f"{sum(s * i for s, i in zip(sub, its)) / sum(sub):.2f} | "
                  f"{100 * statistics.mean(mean_c):.3f} % | {100 * max(max_c):.2f} % | "
                  f"{r['wall'] / simulated:.1f} |", flush=True)


if __name__ == "__main__":
    main()
