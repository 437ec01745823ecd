"""Does a resting tank settle? The 3D hydrostatic tank, per frame, in a checkout's own defaults.

    .venv/bin/python benchmarks/tank_settling.py [CHECKOUT] [--resolution 30] [--seconds 2]

Runs `tank.TankSetup(dim=3, resolution=R, seconds=S)` (no `[solver]` keys: the default
mode; R = 30 is 54,000 particles, past the coarse correction's TWO_LEVEL_FROM) with the
pbf_cli/ of CHECKOUT (default: this one) and prints, over the second half of the frames, the
mean of the mean particle speed, the largest and the mean max speed, the largest max
compression and the centroid's range, then the mean speed of every 5th frame: a tank that
settles decays; one that breathes does not. Two checkouts compare in two runs (the figures are
deterministic for a given CPU; only the wall time is not).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkout", nargs="?", default=str(Path(__file__).resolve().parent.parent))
    ap.add_argument("--resolution", type=int, default=30, help="layers across the depth")
    ap.add_argument("--seconds", type=float, default=2.0, help="simulated")
    args = ap.parse_args()
    sys.path.insert(0, args.checkout)
    import numpy as np
    from variants import layout_module  # a checkout of either layout

    tank = layout_module("pbf_cli", "measure.tank", "validation")
    parse_scene = layout_module("pbf_cli", "scene.parse", "scene").parse_scene
    init_taichi = layout_module("pbf_cli", "sim.backend", "backend").init_taichi
    Simulation = layout_module("pbf_cli", "sim.runner", "runner").Simulation

    init_taichi("cpu")
    setup = tank.TankSetup(dim=3, resolution=args.resolution, seconds=args.seconds)
    sim = Simulation(parse_scene(tank.tank_toml(setup), "<hydrostatic tank>"))
    rows = []

    def write(index, state, stats):
        speed = np.linalg.norm(state["velocities"], axis=1)
        rows.append((float(speed.mean()), stats["max_speed"], stats["max_compression"],
                     float(state["positions"][:, 1].mean())))

    sim.run(sim.scene.scene.frames, write)
    a = np.array(rows)
    late = a[len(a) // 2:]
    print(f"{args.checkout}: {sim.n} particles, {len(a) - 1} frames; second half: mean speed "
          f"{late[:, 0].mean():.4f} m/s, max speed {late[:, 1].max():.3f} (mean "
          f"{late[:, 1].mean():.3f}) m/s, max compression {100 * late[:, 2].max():.2f} %, "
          f"centroid {late[:, 3].min():.5f}-{late[:, 3].max():.5f} m")
    print("mean speed, every 5th frame:", " ".join(f"{x:.3f}" for x in a[::5, 0]))


if __name__ == "__main__":
    main()
