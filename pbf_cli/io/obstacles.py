"""The obstacles of a run, for the artist: `obstacles/NAME.ply` (world coordinates at t = 0)
and what the manifest says of them (source, checksums, translation per frame)."""

from __future__ import annotations

from pathlib import Path

from ..geometry.solids import obstacle_solids, surface_ply
from ..scene.schema import Scene
from .manifest import sha256_file
from .ply import write_atomic

OBSTACLE_DIR = "obstacles"


def write_obstacles(out: Path, scene: Scene) -> list[dict]:
    """Write each obstacle's surface once; returns the manifest's `obstacles` list."""
    if not scene.obstacles:
        return []
    folder = Path(out) / OBSTACLE_DIR
    folder.mkdir(exist_ok=True)
    listed = []
    for o, solid in zip(scene.obstacles, obstacle_solids(scene)):
        path = folder / f"{o.name}.ply"
        write_atomic(path, surface_ply(solid))
        entry = {"name": o.name, "file": f"{OBSTACLE_DIR}/{path.name}", "shape": o.shape.kind,
                 "sha256": sha256_file(path), "moving": o.moving,
                 "translation_at_0": list(o.translation(0.0))}
        if o.shape.kind == "mesh":
            entry.update(mesh=o.shape.mesh, mesh_sha256=o.shape.mesh_sha256,
                         triangles=solid.faces)
        listed.append(entry)
    return listed


def frame_translations(scene: Scene, t: float) -> dict[str, list[float]] | None:
    """Each moving obstacle's translation at time t, relative to its file (which is at t = 0):
    add it to the file's vertices to place the obstacle in that frame."""
    moving = [o for o in scene.obstacles if o.moving]
    if not moving:
        return None
    return {o.name: [round(b - a, 12) for a, b in zip(o.translation(0.0), o.translation(t))]
            for o in moving}
