"""What obstacles cost: mesh preprocessing, and the substep with and without the obstacle.

    .venv/bin/python benchmarks/obstacle_cost.py [--triangles 100000] [--substeps 40]

1. Preprocessing of a closed mesh obstacle of about --triangles triangles (a torus 0.34 m
   across, the size of configs/obstacle_3d.toml's rock) at that scene's spacing: mesh load,
   the distance field (inside test + distances) and the peak memory it took (tracemalloc).
2. configs/obstacle_3d.toml against the same scene without its [[obstacle]] table, stepped in
   alternation in one process (this VM's speed drifts; a paired run sees both alike) from
   t = 0.5 s, when the front has reached the rock: median ms per substep of each and the
   median ratio.
3. (--rest) A 2D tank 0.6 m wide, 0.3 m of water at spacing 0.01 m, a 0.2 x 0.08 m box
   submerged in it, settled for 1 s (20 substeps per 30 fps frame, error target 0.001): mean
   compression of the interior, of the layer touching the walls and of the layer touching the
   box, and the closest any particle centre came to the box. (--rest-3d) The same for a 3D
   tank 0.4 m wide, 0.3 m of water at spacing 0.02 m, a sphere of radius 0.08 m submerged.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np
import trimesh

ROOT = Path(__file__).resolve().parent.parent


def preprocessing(triangles: int) -> None:
    from pbf_cli.geometry.solids import sdf_bytes, sdf_grid
    from pbf_cli.scene.parse import load_scene

    minor = 100
    major = max(triangles // (2 * minor), 3)
    torus = trimesh.creation.torus(major_radius=0.12, minor_radius=0.05, major_sections=major,
                                   minor_sections=minor)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        torus.export(tmp / "big.ply")
        text = (ROOT / "configs" / "obstacle_3d.toml").read_text()
        text = text.replace('mesh = "meshes/rock.ply"', f'mesh = "{tmp / "big.ply"}"')
        text = text.replace("translate = [0.65, 0.1, 0.2]", "translate = [0.65, 0.2, 0.2]")
        (tmp / "scene.toml").write_text(text)
        tracemalloc.start()
        t0 = time.perf_counter()
        sc = load_scene(tmp / "scene.toml")  # reads, checks and transforms the mesh
        t1 = time.perf_counter()
        from pbf_cli.geometry.solids import obstacle_solids

        (solid,) = obstacle_solids(sc)
        spacing = sc.fluid.spacing
        spec, values = sdf_grid(solid, spacing, sc.solver.kernel_ratio * spacing)
        t2 = time.perf_counter()
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    print(f"mesh: {solid.faces} triangles, closed {solid.closed}; spacing {spacing} m")
    print(f"load + checks: {t1 - t0:.2f} s; distance field {'x'.join(map(str, spec.shape))} "
          f"({spec.points} points): {t2 - t1:.2f} s; solver memory "
          f"{sdf_bytes(spec) / 2**20:.1f} MiB; peak while preprocessing {peak / 2**20:.0f} MiB")


def substep_cost(substeps: int) -> None:
    from pbf_cli.scene.parse import load_scene
    from pbf_cli.sim.backend import init_taichi
    from pbf_cli.sim.runner import Simulation

    init_taichi("cpu", threads=None)
    with_rock = load_scene(ROOT / "configs" / "obstacle_3d.toml")
    without = dataclasses.replace(with_rock, obstacles=())
    sims = {"with the rock": Simulation(with_rock), "without": Simulation(without)}
    s = with_rock.solver
    dt = 1.0 / (with_rock.scene.fps * 8)
    for sim in sims.values():  # compile, and let the front reach the rock (0.5 s)
        for _ in range(120):
            sim.solver.step(dt, s.max_iterations, s.max_density_error, s.min_iterations)[0]
    times = {k: [] for k in sims}
    iters = {k: 0 for k in sims}
    import taichi as ti

    for k in range(substeps):
        order = list(sims) if k % 2 == 0 else list(sims)[::-1]
        for name in order:
            ti.sync()
            t0 = time.perf_counter()
            used = sims[name].solver.step(dt, s.max_iterations, s.max_density_error,
                                          s.min_iterations)[0]
            ti.sync()
            times[name].append(time.perf_counter() - t0)
            iters[name] += used
    a, b = np.array(times["with the rock"]), np.array(times["without"])
    for name, t in (("with the rock", a), ("without", b)):
        print(f"{name:14s} {np.median(t) * 1e3:7.2f} ms/substep, "
              f"{iters[name] / substeps:.2f} iterations/substep")
    print(f"ratio (with / without), median of paired substeps: {np.median(a / b):.3f}; per "
          f"iteration: {np.median(a) / iters['with the rock'] / (np.median(b) / iters['without']):.3f}")


REST_SCENE = """
[scene]
dimension = 2
frames = 30
fps = 30
[domain]
min = [0.0, 0.0]
max = [0.6, 0.6]
[fluid]
spacing = 0.01
[[fluid.block]]
min = [0.0, 0.0]
max = [0.6, 0.3]
[solver]
substeps = 20
max_density_error = 0.001
[[obstacle]]
box = { min = [0.2, 0.1], max = [0.4, 0.18] }
"""


REST_SCENE_3D = """
[scene]
dimension = 3
frames = 30
fps = 30
[domain]
min = [0.0, 0.0, 0.0]
max = [0.4, 0.5, 0.4]
[fluid]
spacing = 0.02
[[fluid.block]]
min = [0.0, 0.0, 0.0]
max = [0.4, 0.3, 0.4]
[solver]
substeps = 20
max_density_error = 0.001
[[obstacle]]
sphere = { centre = [0.2, 0.14, 0.2], radius = 0.08 }
"""


def rest(text: str = REST_SCENE) -> None:
    from pbf_cli.geometry.solids import obstacle_solids
    from pbf_cli.scene.parse import parse_scene
    from pbf_cli.sim.backend import init_taichi
    from pbf_cli.sim.runner import Simulation

    init_taichi("cpu", threads=None)
    sc = parse_scene(text, "<rest>")
    sim = Simulation(sc)
    (solid,) = obstacle_solids(sc)
    d = sim.layout.spacing
    closest = [np.inf]

    def write(index, state, stats):
        closest[0] = min(closest[0], float(solid.signed_distance(state["positions"]).min()))
        if index == sc.scene.frames:
            pos, rho = state["positions"], state["density_ratio"]
            box = solid.signed_distance(pos)
            wall = np.minimum(pos, np.array(sc.domain.max) - pos).min(axis=1)
            below = pos[:, 1] < pos[:, 1].max() - 3 * d
            for name, m in (("interior", below & (box > 2.5 * d) & (wall > 2.5 * d)),
                            ("touching walls", below & (wall < 0.75 * d) & (box > 2.5 * d)),
                            ("touching the solid", below & (box < 0.75 * d))):
                c = np.maximum(rho[m] - 1.0, 0.0).mean()
                print(f"{name:17s} {m.sum():5d} particles, mean compression {c:.3%}")
            print(f"max speed {np.linalg.norm(state['velocities'], axis=1).max():.3f} m/s")

    sim.run(sc.scene.frames, write)
    print(f"closest centre to the solid over all frames: {closest[0] / d:.3f} spacings")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--triangles", type=int, default=100_000)
    ap.add_argument("--substeps", type=int, default=40)
    ap.add_argument("--skip-preprocessing", action="store_true")
    ap.add_argument("--rest", action="store_true", help="only the 2D resting-tank figures")
    ap.add_argument("--rest-3d", action="store_true", help="only the 3D resting-tank figures")
    args = ap.parse_args()
    if args.rest or args.rest_3d:
        return rest(REST_SCENE_3D if args.rest_3d else REST_SCENE)
    if not args.skip_preprocessing:
        preprocessing(args.triangles)
    substep_cost(args.substeps)


if __name__ == "__main__":
    main()
