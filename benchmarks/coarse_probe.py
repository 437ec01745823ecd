"""Probe (not in the solver): would a coarse-grid correction of the bulk compression cut the
Jacobi corrections a substep needs? The lever the README's "Speed at equal error" names next.

    .venv/bin/python benchmarks/coarse_probe.py [--before 25] [--substeps 120] [--beta 1.0]
        [--peak 0.012] [--poisson 30] [--cell 2]

Simulates `dam_break_3d` in the default mode up to frame `--before`, then runs `--substeps`
substeps of a fixed dt (a frame / 6, about what CFL 1 picks there) twice from that state, with
the default loop (Chebyshev, reused denominators, mean 0.1 % and the peak bound `--peak`):
without, and with a coarse step after the prediction. The coarse step, in NumPy: the mean of
max(rho/rho0 - 1, 0) per cell of `--cell` x h (cells with fewer than 6 x cell^3 particles are
air, phi = 0; walls are Neumann), `--poisson` Jacobi sweeps of lap(phi) = -C, and every particle
moved by -beta grad(phi) of phi's trilinear interpolant, then the usual loop. Prints per variant
the corrections per substep, after how many the mean alone was met, the first pass's mean
compression, the kinetic energy and the mean height at the end. Only corrections are compared:
the coarse step's cost (one more density pass, the grid) is not timed here.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from pathlib import Path

import numpy as np


def coarse_displacement(x, density, origin, cell, shape, sweeps, at=None):
    """-grad(phi) at `at` (default x), lap(phi) = -C on cells of size `cell` (C: the mean of
    rho/rho0 - 1 over the particles x in the cell, when positive)."""
    c = np.clip(np.floor((x - origin) / cell).astype(int), 0, shape - 1)
    flat = np.ravel_multi_index(c.T, shape)
    count = np.bincount(flat, minlength=shape.prod()).reshape(shape)
    total = np.bincount(flat, density - 1.0, minlength=shape.prod()).reshape(shape)
    per_cell = 6 * round(cell / CELL_H) ** 3
    fluid = count >= per_cell
    source = np.where(fluid, np.maximum(total / np.maximum(count, 1), 0.0), 0.0) * cell * cell
    phi = np.zeros(shape)
    dim = len(shape)
    for _ in range(sweeps):
        acc, n = np.zeros(shape), np.zeros(shape)
        for a in range(dim):
            for sgn in (1, -1):
                valid = np.ones(shape, bool)
                edge = [slice(None)] * dim
                edge[a] = -1 if sgn == 1 else 0
                valid[tuple(edge)] = False  # beyond a wall: no neighbour (Neumann)
                acc += np.where(valid, np.roll(phi, -sgn, axis=a), 0.0)
                n += valid
        phi = np.where(fluid, (acc + source) / n, 0.0)
    x = x if at is None else at
    u = (x - origin) / cell - 0.5
    i0 = np.clip(np.floor(u).astype(int), -1, shape - 1)
    f = u - i0
    padded = np.pad(phi, 1, mode="edge")
    d = np.zeros_like(x, dtype=np.float64)
    for corner in range(1 << dim):
        o = [(corner >> a) & 1 for a in range(dim)]
        value = padded[tuple(i0[:, a] + o[a] + 1 for a in range(dim))]
        for a in range(dim):
            term = value * (1.0 if o[a] else -1.0) / cell
            for b in range(dim):
                if b != a:
                    term = term * (f[:, b] if o[b] else 1.0 - f[:, b])
            d[:, a] -= term
    return d


CELL_H = 1.0


def main() -> None:
    global CELL_H
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", type=int, default=25)
    ap.add_argument("--substeps", type=int, default=120)
    ap.add_argument("--beta", type=float, default=1.0)
    ap.add_argument("--peak", type=float, default=0.012)
    ap.add_argument("--poisson", type=int, default=30)
    ap.add_argument("--cell", type=int, default=2, help="coarse cell, in kernel radii h")
    ap.add_argument("--source", choices=("predicted", "committed"), default="predicted",
                    help="the compression splatted: of the prediction (one more density pass) "
                         "or of the committed state (the last pass's, free)")
    args = ap.parse_args()

    from pbf_cli.sim.backend import init_taichi

    init_taichi("cpu", None)
    from pbf_cli.scene.parse import parse_scene
    from pbf_cli.sim.runner import Simulation

    path = "configs/dam_break_3d.toml"
    text = "\n".join(line for line in Path(path).read_text().splitlines()
                     if not line.strip().startswith(("iterations", "substeps")))
    scene = parse_scene(text, path)
    sim = Simulation(dataclasses.replace(scene, solver=dataclasses.replace(
        scene.solver, guard=False)))
    s, sc = sim.solver, scene.solver
    for _ in range(args.before):
        sim.advance_frame()
    start = s.snapshot()
    dt = sim.frame_dt / 6
    CELL_H = s.h
    cell = s.h * args.cell
    shape = np.array([int(math.ceil(c / args.cell)) for c in s.grid.cells])
    origin = np.array(s.grid.origin)

    def substep(coarse: bool):
        if coarse and args.source == "committed":
            # the last pass's densities are those of the committed positions: no extra pass
            x0, d0 = s.positions.to_numpy(), s.density_ratio.to_numpy()
        s.predict_positions(dt, s.tick)
        s.grid.build(s.predicted, s.reorder_particles)
        nbrs = s.grid.neighbours
        if coarse and args.source == "committed":
            x = s.predicted.to_numpy()
            d = coarse_displacement(x0, d0, origin, cell, shape, args.poisson, at=x)
            s.predicted.from_numpy((x + args.beta * d).astype(np.float32))
        elif coarse:
            s.compute_lambdas(nbrs, True)
            x = s.predicted.to_numpy()
            d = coarse_displacement(x, s.density_ratio.to_numpy(), origin, cell, shape,
                                    args.poisson)
            s.predicted.from_numpy((x + args.beta * d).astype(np.float32))
        rho, used, mean_met, first = sc.chebyshev_rho, 0, None, None
        s.chebyshev_start()
        omega, k, last = 1.0, 0, math.inf
        for it in range(sc.max_iterations):  # PBFSolver.step's loop, with the peak as given
            s.compute_lambdas(nbrs, it == 0)
            now, peak = s.compression_sum[None] * 1e-9 / s.n, s.compression_peak[None]
            first = now if first is None else first
            if now > last or now > 0.05 or peak > 0.1:
                k = 0
            last = now
            if used >= 1 and now <= sc.max_density_error:
                mean_met = used if mean_met is None else mean_met
                if peak <= args.peak:
                    break
            omega = 1.0 if k == 0 else (2.0 / (2.0 - rho * rho) if k == 1
                                        else 4.0 / (4.0 - rho * rho * omega))
            k += 1
            s.apply_position_deltas(nbrs, s.tick, it + 1, omega)
            used = it + 1
        s.update_velocities(dt)
        s.commit_positions()
        s.tick += 1
        return used, mean_met if mean_met is not None else used, first

    print(f"dam_break_3d from frame {args.before}, {args.substeps} substeps of {1e3 * dt:.2f} ms, "
          f"peak bound {100 * args.peak:g} %")
    for coarse in (False, True):
        s.restore(start)
        rows = np.array([substep(coarse) for _ in range(args.substeps)], dtype=float)
        v = s.velocities.to_numpy()
        label = (f"coarse ({args.source}, cells {args.cell} h, {args.poisson} sweeps, beta {args.beta:g})"
                 if coarse else "default loop")
        print(f"  {label:42s} corrections/substep {rows[:, 0].mean():.2f}  mean alone met "
              f"after {rows[:, 1].mean():.2f}  first pass {100 * rows[:, 2].mean():.3f} %  "
              f"KE {0.5 * (v ** 2).sum(1).mean():.4f} J/kg  mean height "
              f"{s.positions.to_numpy()[:, 1].mean():.4f} m")


if __name__ == "__main__":
    main()
