"""`pbf validate`: what a scene would run, in plain lines, and what looks risky.

`pbf run` applies the same checks before Taichi starts: it prints the warnings (unless --quiet)
and refuses (exit 2) a fixed-mode scene predicted to compress by more than REFUSE_COMPRESSION.
"""

from __future__ import annotations

import math

from ..geometry.seeding import Layout
from ..scene.schema import Scene
from ..solver.model import (
    AUTO_CFL,
    AUTO_CFL_LARGE,
    TWO_LEVEL_FROM,
    build_model,
    estimated_compression,
    resolve_cfl,
    second_level_runs,
)

COMPRESSION_WARNING = 0.03
# A fixed-mode scene predicted to compress this much is refused: the boiling tank of issue 8
# (20 layers, 4 substeps x 4 iterations at 30 fps) is predicted at ~34 % and measured boiling to
# twice its height; at 16 substeps (predicted ~2 %) it settles within 3 %.
REFUSE_COMPRESSION = 0.10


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
    cfl = resolve_cfl(s.cfl, second_level_runs(s.coarse_correction, layout.particles,
                                                scene.domain.size, model.h))
    substeps = (f"{s.substeps} per frame (dt = {dt * 1e3:.4g} ms)" if cfl is None else
                f"{s.substeps}..{s.max_substeps} per frame by CFL {cfl:g}"
                + (f" (auto: {AUTO_CFL_LARGE:g} from {TWO_LEVEL_FROM:,} particles with the "
                   f"coarse correction, else {AUTO_CFL:g})" if s.cfl == "auto" else ""))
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
        f"mode:        {s.mode()}",
        f"substeps:    {substeps}",
        f"iterations:  {iterations}",
        f"terms:       {', '.join(terms) if terms else 'none (density constraint and walls only)'}",
        f"guard:       {'on (pbf_cli/sim/guard.py bounds)' if s.guard else 'off (solver.guard = false)'}",
        f"memory:      about {memory / 2**20:.0f} MiB",
    ]
    if scene.obstacles:
        from ..geometry.solids import describe_obstacles

        lines += describe_obstacles(scene, layout.spacing, model.h)
        lines.append(f"removed:     {layout.removed} lattice points inside obstacles (not seeded)")
    if scene.has_flow:
        from .flow import describe_flow

        lines += describe_flow(scene, layout, mass, memory)
    warnings, _ = preflight(scene, layout)
    return lines, warnings


def preflight(scene: Scene, layout: Layout) -> tuple[list[str], str | None]:
    """(warnings, refusal): what `pbf validate` warns of, and why `pbf run` would refuse the
    scene (None if it would not)."""
    s = scene.solver
    dt = 1.0 / (scene.scene.fps * s.substeps)
    warnings, refusal = [], None
    # emitted fluid may fill the tank: count its whole height
    full = scene.domain.size[1] if scene.emitters else 0.0
    depth = max([b.size[1] for b in scene.fluid.blocks] + [full])
    g = math.sqrt(sum(x * x for x in s.gravity))
    if not s.error_target:  # the error target iterates (and redoes frames) until it holds
        est = estimated_compression(g, dt, layout.spacing, depth, s.iterations)
        what = (f"a {depth:g} m column at dt = {dt * 1e3:.3g} ms with {s.iterations} iterations "
                f"compresses by roughly {est:.0%}")
        if est > REFUSE_COMPRESSION and s.guard:
            refusal = (f"{scene.source}: solver.iterations: {what} (more than "
                       f"{REFUSE_COMPRESSION:.0%}); remove solver.iterations to use the default "
                       f"error-target mode, or raise solver.substeps (they help far more than "
                       f"iterations); solver.guard = false runs it regardless")
        elif est > COMPRESSION_WARNING:
            warnings.append(f"solver.substeps: {what}; raise substeps (they help far more than "
                            f"iterations) or remove solver.iterations")
    # A particle falling the height of the fluid reaches sqrt(2 g H); a substep that moves it more
    # than a spacing (CFL > 1) stays finite but is inaccurate (measured: CFL 10-30 at 24 fps
    # with one substep, speeds several times the physical ones).
    top = max([b.max[1] for b in scene.fluid.blocks]
              + [scene.domain.max[1] if scene.emitters else -math.inf]) - scene.domain.min[1]
    courant = math.sqrt(2.0 * g * top) * dt / layout.spacing
    if s.cfl is None and courant > 1.0:
        warnings.append(f"solver.substeps: at dt = {dt * 1e3:.3g} ms a particle falling {top:g} m "
                        f"moves {courant:.1f} spacings per substep (CFL > 1); raise substeps or "
                        f"set solver.cfl")
    return warnings, refusal


def _box(v) -> str:
    return "[" + ", ".join(f"{x:g}" for x in v) + "]"
