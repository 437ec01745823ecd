"""Validation at rest: a block of liquid filling a tank's width settles under gravity in the
default solver mode (no [solver] keys). Its free surface must stay where it started (within
HEIGHT_TOLERANCE) and its interior compression under INTERIOR_COMPRESSION_TARGET: the hydrostatic
case of `pbf validate-physics tank`."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..scene.parse import parse_scene
from .validation import toml_vector


@dataclass(frozen=True)
class TankSetup:
    """A block of liquid filling a tank's width, settling under gravity: nothing should move."""

    dim: int = 2
    depth: float = 0.2  # block height H [m]
    width: float = 2.0  # tank width, in H (the block fills it)
    resolution: int = 20  # particles across H
    seconds: float = 1.0  # simulated
    fps: float = 30.0
    # Solver keys written into the scene; None = not written. With all of them None the scene
    # has no [solver] table at all: the default mode (error target 0.1 %, CFL 0.4), which is
    # what this case validates.
    max_density_error: float | None = None
    iterations: int | None = None  # fixed mode
    substeps: int | None = None


@dataclass
class TankResult:
    setup: TankSetup
    particles: int
    height_ratio: float  # settled height 2 * mean(y) / initial block height (the centroid)
    surface_ratio: float  # mean height of the top layer's particles (+ d/2) / initial height
    interior_compression: float  # mean compression more than a kernel radius below the surface
    mean_compression: float
    max_compression: float
    max_speed: float  # at the end [m/s]
    iterations: float  # mean per substep
    substeps: int  # total
    wall_seconds: float


def tank_toml(s: TankSetup) -> str:
    W, H, d = s.width * s.depth, s.depth, s.depth / s.resolution
    z = [0.5 * W] if s.dim == 3 else []
    lo, hi = [0.0, 0.0] + ([0.0] if s.dim == 3 else []), [W, 2.0 * H] + z
    keys = {"max_density_error": s.max_density_error, "iterations": s.iterations,
            "substeps": s.substeps}
    solver = "".join(f"{k} = {x!r}\n" for k, x in keys.items() if x is not None)
    return (f"[scene]\nname = \"hydrostatic_tank\"\ndimension = {s.dim}\n"
            f"frames = {int(round(s.seconds * s.fps))}\nfps = {s.fps!r}\n\n"
            f"[domain]\nmin = {toml_vector(lo)}\nmax = {toml_vector(hi)}\n\n"
            f"[fluid]\nspacing = {d!r}\n\n"
            f"[[fluid.block]]\nmin = {toml_vector(lo)}\nmax = {toml_vector([W, H] + z)}\n"
            + (f"\n[solver]\n{solver}" if solver else ""))


def surface_height(positions: np.ndarray, per_layer: int, spacing: float) -> float:
    """Mean height of the `per_layer` highest particles (one lattice layer), plus half a spacing."""
    y = np.sort(positions[:, 1].astype(np.float64))[::-1][:per_layer]
    return float(y.mean() + 0.5 * spacing)


def run_tank(s: TankSetup) -> TankResult:
    from ..sim.runner import Simulation

    sim = Simulation(parse_scene(tank_toml(s), "<hydrostatic tank>"))
    frames: list[dict] = []
    t0 = time.perf_counter()
    sim.run(sim.scene.scene.frames, lambda i, st, stats: frames.append(stats))
    wall = time.perf_counter() - t0
    state = sim.state()
    d = sim.layout.spacing
    # A level layer over a flat floor, filling the tank's width, has its centroid at H / 2.
    height = 2.0 * float(state["positions"][:, 1].astype(np.float64).mean())
    per_layer = int(round(s.width * s.resolution * (s.width / 2.0 * s.resolution
                                                    if s.dim == 3 else 1)))
    surface = surface_height(state["positions"], per_layer, d)
    deep = state["positions"][:, 1] < surface - sim.model.h
    compression = np.maximum(state["density_ratio"].astype(np.float64) - 1.0, 0.0)
    stepped = frames[1:]
    return TankResult(
        setup=s, particles=sim.n, height_ratio=height / s.depth, surface_ratio=surface / s.depth,
        interior_compression=float(compression[deep].mean()),
        mean_compression=frames[-1]["mean_compression"],
        max_compression=frames[-1]["max_compression"], max_speed=frames[-1]["max_speed"],
        iterations=float(sum(f["iterations"] * f["substeps"] for f in stepped)
                         / max(sum(f["substeps"] for f in stepped), 1)),
        substeps=sum(f["substeps"] for f in stepped), wall_seconds=wall)


HEIGHT_TOLERANCE = 0.01  # settled height within 1 % of the initial block height
INTERIOR_COMPRESSION_TARGET = 0.005  # interior mean compression <= 0.5 %


def tank_lines(r: TankResult) -> list[str]:
    s = r.setup

    def verdict(ok: bool) -> str:
        return "met" if ok else "MISSED"

    mode = parse_scene(tank_toml(s), "<hydrostatic tank>").solver.mode()
    return [
        f"hydrostatic tank, {s.dim}D, {s.resolution} particles deep ({r.particles} particles), "
        f"{s.seconds:g} s, {mode}, {r.iterations:.1f} iterations per substep, "
        f"{r.substeps} substeps, {r.wall_seconds:.1f} s wall",
        f"  settled height / initial: {r.height_ratio:.4f} (centroid), {r.surface_ratio:.4f} "
        f"(top layer); within {HEIGHT_TOLERANCE:.0%}: "
        f"{verdict(abs(r.height_ratio - 1.0) <= HEIGHT_TOLERANCE)}",
        f"  interior mean compression: {100 * r.interior_compression:.3f} % "
        f"(<= {100 * INTERIOR_COMPRESSION_TARGET:g} %: "
        f"{verdict(r.interior_compression <= INTERIOR_COMPRESSION_TARGET)}); whole tank mean "
        f"{100 * r.mean_compression:.3f} %, max {100 * r.max_compression:.2f} %; "
        f"max speed {r.max_speed:.3g} m/s",
    ]
