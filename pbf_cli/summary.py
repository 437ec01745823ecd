"""`pbf validate`: what a scene would run, in plain lines, and what looks risky."""

from __future__ import annotations

import math

from .layout import Layout
from .scene import Scene
from .solver.model import build_model, estimated_compression

COMPRESSION_WARNING = 0.03


def describe(scene: Scene, layout: Layout, memory: int) -> tuple[list[str], list[str]]:
    s = scene.solver
    model = build_model(scene.dim, layout.spacing, s.kernel_ratio, s.relaxation, s.kernel)
    mass = model.rest_volume * scene.fluid.rest_density
    dt = 1.0 / (scene.scene.fps * s.substeps)
    terms = [name for name, on in (("tensile", s.tensile), ("viscosity", s.viscosity),
                                   ("vorticity", s.vorticity), ("wall friction", s.wall_friction),
                                   ("pusher", scene.pusher)) if on]
    unit = "kg" if scene.dim == 3 else "kg/m"
    iterations = (f"{s.iterations} per substep" if s.max_density_error is None else
                  f"{s.min_iterations}..{s.max_iterations} to mean compression "
                  f"<= {s.max_density_error:g}")
    substeps = (f"{s.substeps} per frame (dt = {dt * 1e3:.4g} ms)" if s.cfl is None else
                f"{s.substeps}..{s.max_substeps} per frame by CFL {s.cfl:g}")
    lines = [
        f"scene:       {scene.scene.name} ({scene.source})",
        f"dimension:   {scene.dim}",
        f"particles:   {layout.particles} in {len(layout.counts)} block(s): "
        + ", ".join(str(c) for c in layout.counts),
        f"spacing:     {layout.spacing:.6g} m",
        f"kernel:      radius {model.h:.6g} m ({s.kernel_ratio:g} x spacing), "
        f"{model.rest_neighbours} rest neighbours",
        f"mass:        {mass:.6g} {unit} per particle (rest density {scene.fluid.rest_density:g} kg/m^3)",
        f"domain:      {_box(scene.domain.min)} .. {_box(scene.domain.max)} m",
        f"frames:      {scene.scene.frames} at {scene.scene.fps:g} fps "
        f"({scene.scene.frames / scene.scene.fps:.4g} s simulated)",
        f"substeps:    {substeps}",
        f"iterations:  {iterations}",
        f"terms:       {', '.join(terms) if terms else 'none (density constraint and walls only)'}",
        f"memory:      about {memory / 2**20:.0f} MiB",
    ]
    if scene.obstacles:
        from .geometry import describe_obstacles

        lines += describe_obstacles(scene, layout.spacing, model.h)
        lines.append(f"removed:     {layout.removed} lattice points inside obstacles (not seeded)")
    warnings = []
    depth = max(b.size[1] for b in scene.fluid.blocks)
    g = math.sqrt(sum(x * x for x in s.gravity))
    iters = s.max_iterations if s.max_density_error is not None else s.iterations
    est = estimated_compression(g, dt, layout.spacing, depth, iters)
    if est > COMPRESSION_WARNING:
        warnings.append(f"solver.substeps: a {depth:g} m column at dt = {dt * 1e3:.3g} ms with "
                        f"{iters} iterations compresses by roughly {est:.0%}; raise substeps "
                        f"(they help far more than iterations)")
    # A particle falling the height of the fluid reaches sqrt(2 g H); a substep that moves it more
    # than a spacing (CFL > 1) stays finite but is inaccurate (measured: CFL 10-30 at 24 fps
    # with one substep, speeds several times the physical ones).
    top = max(b.max[1] for b in scene.fluid.blocks) - scene.domain.min[1]
    courant = math.sqrt(2.0 * g * top) * dt / layout.spacing
    if s.cfl is None and courant > 1.0:
        warnings.append(f"solver.substeps: at dt = {dt * 1e3:.3g} ms a particle falling {top:g} m "
                        f"moves {courant:.1f} spacings per substep (CFL > 1); raise substeps or "
                        f"set solver.cfl")
    return lines, warnings


def _box(v) -> str:
    return "[" + ", ".join(f"{x:g}" for x in v) + "]"
