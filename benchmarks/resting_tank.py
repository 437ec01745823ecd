"""Resting-tank 'boiling': speed left in a tank that should be still, per kernel choice.

    .venv/bin/python benchmarks/resting_tank.py [--seconds 1.0]

A block filling the tank's width is released at rest; after `seconds` we report the mean and
max particle speed (m/s), the lowest particle's height over the spacing (0.5 = where the mirrored
lattice puts the bottom row), and the interior mean density ratio. Lower speeds are better.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from pbf_cli.scene.parse import parse_scene
from pbf_cli.sim.backend import init_taichi

SCENES = {
    2: "[domain]\nmin=[0,0]\nmax=[0.5,0.6]\n[fluid]\nspacing=0.01\n[[fluid.block]]\n"
       "min=[0,0]\nmax=[0.5,0.3]\n",
    3: "[domain]\nmin=[0,0,0]\nmax=[0.3,0.5,0.3]\n[fluid]\nspacing=0.02\n[[fluid.block]]\n"
       "min=[0,0,0]\nmax=[0.3,0.3,0.3]\n",
}


def measure(dim: int, kernel: str, substeps: int, iterations: int, seconds: float) -> dict:
    from pbf_cli.sim.runner import Simulation

    text = (f"[scene]\ndimension={dim}\nfps=30\n" + SCENES[dim] +
            f"[solver]\nsubsteps={substeps}\niterations={iterations}\nkernel=\"{kernel}\"\n")
    sim = Simulation(parse_scene(text, f"resting_{dim}d"))
    t0 = time.perf_counter()
    for _ in range(int(round(seconds * 30))):
        sim.advance_frame()
    wall = time.perf_counter() - t0
    st = sim.state()
    speed = np.sqrt((st["velocities"].astype(np.float64) ** 2).sum(axis=1))
    y = st["positions"][:, 1]
    interior = y < 0.2
    return {"dim": dim, "kernel": kernel, "substeps": substeps, "iterations": iterations,
            "mean_speed": speed.mean(), "max_speed": speed.max(),
            "bottom_over_d": y.min() / sim.layout.spacing,
            "interior_density": st["density_ratio"][interior].mean(), "wall_s": wall}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=1.0)
    args = ap.parse_args()
    init_taichi("cpu")
    print("dim kernel       substeps its  mean|v| m/s  max|v| m/s  bottom/d  rho/rho0 interior")
    for dim in (2, 3):
        for kernel in ("cubic", "poly6_spiky"):
            for substeps in (8, 32):
                r = measure(dim, kernel, substeps, 4, args.seconds)
                print(f"{dim}   {kernel:12s} {substeps:8d} {4:3d}  {r['mean_speed']:11.4f} "
                      f"{r['max_speed']:11.4f} {r['bottom_over_d']:9.3f}  "
                      f"{r['interior_density']:.4f}")


if __name__ == "__main__":
    main()
