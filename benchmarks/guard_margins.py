"""How far healthy runs stay from the stability guard's bounds (pbf_cli/guard.py).

    .venv/bin/python benchmarks/guard_margins.py [--frames N] [--only NAME,...]

Runs every bundled scene (its first N frames; all of them when N is 0; a fixed-mode one in the
default mode too), the validation cases (2D dam break at a/20, the hydrostatic tank in 2D and
3D, and a 3D tank past the coarse correction's TWO_LEVEL_FROM particles) and, for contrast, the boiling tank
of issue 8 (fixed 4 substeps x 4 iterations), each with the guard off, and prints the largest
value each guarded quantity reached over frames 1.. against its bound. The margin column is
bound / largest value: how many times over a healthy run would have to grow to be stopped.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pbf_cli.measure import tank  # noqa: E402
from pbf_cli.measure import validation as v  # noqa: E402
from pbf_cli.scene.parse import load_scene, parse_scene  # noqa: E402
from pbf_cli.sim.backend import init_taichi  # noqa: E402
from pbf_cli.sim.guard import MAX_CFL, Bounds  # noqa: E402

BOILING = """[scene]
name = "boiling_tank"
dimension = 2
frames = 30
fps = 30
[domain]
min = [0.0, 0.0]
max = [0.5, 0.4]
[fluid]
spacing = 0.01
[[fluid.block]]
min = [0.0, 0.0]
max = [0.5, 0.2]
[solver]
substeps = 4
iterations = 4
"""


def unguarded(scene):
    return dataclasses.replace(scene, solver=dataclasses.replace(scene.solver, guard=False))


# The bundled scenes that run in the default mode, as they ran in fixed mode before it existed
# (substeps x iterations): a healthy fixed-mode run must not trip the guard either.
FIXED_BEFORE = {"paper_2d": (10, 5), "paper_3d": (8, 4), "dam_break_2d": (32, 4)}


def cases(frames: int):
    for path in sorted((ROOT / "configs").glob("*.toml")):
        sc = load_scene(path)
        sc = sc.with_frames(min(frames, sc.scene.frames) if frames else sc.scene.frames)
        yield path.stem, sc
        if path.stem in FIXED_BEFORE:
            substeps, iterations = FIXED_BEFORE[path.stem]
            yield f"{path.stem} (fixed {substeps} x {iterations})", dataclasses.replace(
                sc, solver=sc.solver.as_fixed(substeps, iterations))
        if not sc.solver.error_target:  # a fixed bundled scene in the default mode too
            default = sc.solver.as_error_target(sc.dim, bool(sc.obstacles))
            yield f"{path.stem} (default mode)", dataclasses.replace(sc, solver=default)
            if default.substeps != 4:  # and as a scene with no [solver] keys: 4 at least
                yield f"{path.stem} (no [solver] keys)", dataclasses.replace(
                    sc, solver=dataclasses.replace(default, substeps=4))
        if path.stem == "paper_3d":  # the moving wall where "auto" steps at CFL 2 (4 at least)
            big = dataclasses.replace(sc, fluid=dataclasses.replace(sc.fluid, particles=60_000),
                                      solver=dataclasses.replace(sc.solver, substeps=4))
            yield f"{path.stem}, 60,000 particles, 4 substeps at least", big
    yield "dambreak 2D a/20", v.dambreak_scene(v.DamBreakSetup(dim=2, resolution=20))
    for dim in (2, 3):
        setup = tank.TankSetup(dim=dim, resolution=20 if dim == 2 else 12)
        yield f"tank {dim}D", parse_scene(tank.tank_toml(setup), f"tank {dim}D")
    # past the coarse correction's TWO_LEVEL_FROM (solver/model.py): 54,000 particles
    setup = tank.TankSetup(dim=3, resolution=30)
    yield "tank 3D, 30 deep", parse_scene(tank.tank_toml(setup), "tank 3D, 30 deep")
    yield "boiling tank (fixed 4 x 4)", parse_scene(BOILING, "boiling")


def measure(scene) -> dict:
    from pbf_cli.sim.runner import Simulation

    sim = Simulation(unguarded(scene))
    worst = dict.fromkeys(("mean_compression", "max_compression", "cfl", "energy_gain"), 0.0)

    def write(index, state, stats):
        if index == 0:
            return
        stats = dict(stats, energy_gain=sim.energy.gain(sim.energy(state), sim.start_energy))
        for k in worst:
            worst[k] = max(worst[k], stats[k])

    t0 = time.perf_counter()
    sim.run(sim.scene.scene.frames, write)
    return {"particles": sim.n, "frames": sim.scene.scene.frames,
            "cfl_setting": sim.scene.solver.cfl,  # "auto" resolved
            "wall": time.perf_counter() - t0, **worst}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60, help="frames per bundled scene (0: all)")
    ap.add_argument("--only", default="", help="comma-separated case names (substrings)")
    args = ap.parse_args()
    init_taichi("cpu")
    print("| case | particles | frames | mode | mean compression | max compression | CFL (bound) | "
          "energy gain | smallest margin |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, scene in cases(args.frames):
        if args.only and not any(w in name for w in args.only.split(",")):
            continue
        r = measure(scene)
        bounds = Bounds.for_cfl(r["cfl_setting"]).as_dict()
        margin = min(bounds[k] / r[k] if r[k] > 0 else float("inf") for k in bounds)
        mode = "error target" if scene.solver.error_target else "fixed"
        print(f"| {name} | {r['particles']} | {r['frames']} | {mode} | "
              f"{100 * r['mean_compression']:.3f} % | {100 * r['max_compression']:.2f} % | "
              f"{r['cfl']:.2f} ({bounds['cfl']:g}) | {r['energy_gain']:+.3f} | {margin:.1f}x |",
              flush=True)
    print(f"bounds: mean compression {100 * bounds['mean_compression']:g} %, max compression "
          f"{100 * bounds['max_compression']:g} %, CFL {MAX_CFL:g} x the CFL stepping's number "
          f"where it is above 1, energy gain {bounds['energy_gain']:g}")


if __name__ == "__main__":
    main()
