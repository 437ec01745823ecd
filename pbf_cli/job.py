"""A batch job: an output folder, its frames and manifest, around one Simulation.

Checks everything about the output folder before Taichi starts, so bad input never leaves
half-written output.
"""

from __future__ import annotations

import os
import platform
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from . import __version__
from .io.manifest import MANIFEST, Manifest
from .io.ply import PlyExporter
from .layout import MAX_PARTICLES, Layout, plan_layout
from .scene import Scene, SceneError
from .solver.model import estimate_memory


class OutputError(ValueError):
    """The output folder cannot be used as asked (bad input: exit code 2)."""


def machine_memory() -> int:
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 8 * 2**30


def check_capacity(scene: Scene, layout: Layout | None = None) -> tuple[Layout, int]:
    """Plans the layout and refuses a scene that would not fit this machine's memory."""
    key = "fluid.spacing" if scene.fluid.spacing is not None else "fluid.particles"
    if scene.fluid.spacing is not None:
        # Count before building the lattice: a tiny spacing must not exhaust memory to find out.
        approx = sum(_lattice_estimate(b.size, scene.fluid.spacing) for b in scene.fluid.blocks)
        if approx > MAX_PARTICLES:
            raise SceneError(scene.source, key, f"about {approx:.3g} particles would need more "
                             f"memory than this machine has; use a larger spacing")
    layout = layout or plan_layout(scene)
    if layout.particles < 1:
        raise SceneError(scene.source, key, "the blocks hold no particle at this spacing; "
                                            "use a smaller spacing or larger blocks")
    need = estimate_memory(scene.dim, layout.particles, layout.spacing, scene.solver.kernel_ratio,
                           scene.domain.size, scene.solver.vorticity is not None)
    have = machine_memory()
    if need > 0.8 * have:
        raise SceneError(scene.source, key, f"{layout.particles} particles need about "
                         f"{need / 2**30:.1f} GiB, more than this machine's "
                         f"{have / 2**30:.1f} GiB allows")
    return layout, need


def _lattice_estimate(size, spacing) -> float:
    n = 1.0
    for s in size:
        n *= max(s / spacing, 0.0)
    return n


def prepare_output(out: Path, overwrite: bool) -> None:
    """Refuse a file, or a folder holding frames, unless --overwrite; never creates anything."""
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out}: is a file, expected a folder")
    if out.is_dir():
        held = sorted(p.name for p in out.iterdir() if _is_ours(p.name))
        if held and not overwrite:
            raise OutputError(f"--out {out}: already holds {held[0]} (and {len(held) - 1} more "
                              f"outputs); pass --overwrite to replace them")
        if not os.access(out, os.W_OK):
            raise OutputError(f"--out {out}: folder is not writable")


def _is_ours(name: str) -> bool:
    return (name.startswith("frame_") and name.endswith(".ply")) or name in (MANIFEST, "checkpoint")


def clear_output(out: Path) -> None:
    for p in out.iterdir():
        if _is_ours(p.name):
            shutil.rmtree(p) if p.is_dir() else p.unlink()


@dataclass
class JobResult:
    frames_written: int
    particles: int
    wall_seconds: float
    substeps: int


def run_job(scene: Scene, out: Path, layout: Layout, progress: Callable | None = None) -> JobResult:
    """Simulate the scene into `out` (already checked by prepare_output; Taichi initialised)."""
    from .runner import Simulation

    sim = Simulation(scene, layout)
    out.mkdir(parents=True, exist_ok=True)
    clear_output(out)
    exporter = PlyExporter(out, scene.dim, scene.output.attributes, scene.fluid.rest_density)
    manifest = Manifest(out, {
        "pbf_version": __version__,
        "platform": f"{platform.system()} {platform.machine()}",
        "scene_file": scene.source,
        "scene_sha256": scene.physics_hash(),
        "dimension": scene.dim,
        "particles": sim.n,
        "spacing": layout.spacing,
        "kernel_radius": sim.model.h,
        "particle_mass": sim.model.rest_volume * scene.fluid.rest_density,
        "scene": scene.to_dict(),
    })
    totals = {"frames": 0, "substeps": 0}
    frame_start = [time.perf_counter()]

    def write(index: int, state: dict, stats: dict) -> None:
        name, digest = exporter.write(index, state)
        now = time.perf_counter()
        manifest.add_frame({"frame": index, "file": name, "time": round(index * sim.frame_dt, 12),
                            "sha256": digest, "wall_seconds": round(now - frame_start[0], 6),
                            **stats})
        manifest.write()
        frame_start[0] = now
        totals["frames"] += 1
        totals["substeps"] += stats["substeps"]

    t0 = time.perf_counter()
    sim.run(scene.scene.frames, write, progress)
    return JobResult(totals["frames"], sim.n, time.perf_counter() - t0, totals["substeps"])
