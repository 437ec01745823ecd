"""The obstacles of a run, for the artist: `obstacles/NAME.ply` (world coordinates at t = 0)
and what the manifest says of them (source, checksums, and per frame the pose that places the
file: x = R x_file + T, R as a quaternion and as degrees about x, y, z)."""

from __future__ import annotations

from pathlib import Path

from ..geometry.motion import euler_from_quat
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
        if o.turning:
            entry["turning"] = True
            if o.angular_velocity:
                entry.update(angular_velocity=list(o.angular_velocity), pivot=list(o.pivot))
        if o.shape.kind == "mesh":
            entry.update(mesh=o.shape.mesh, mesh_sha256=o.shape.mesh_sha256,
                         triangles=solid.faces)
        listed.append(entry)
    return listed


def frame_poses(scene: Scene, t: float) -> dict[str, dict]:
    """The manifest's keys for a frame at time t: `obstacle_translation` (each moving
    obstacle's T) and, where some turn, `obstacle_rotation` (R as a unit quaternion [w, x, y,
    z]) and `obstacle_rotate` (R as degrees about x, then y, then z, as `rotate`): the obstacle
    in that frame is R x + T of its file's vertices x (which are at t = 0)."""
    moving = [o for o in scene.obstacles if o.moving]
    if not moving:
        return {}
    out: dict[str, dict] = {"obstacle_translation": {}}
    for o in moving:
        if not o.turning:  # as before turning solids: the translation since t = 0
            out["obstacle_translation"][o.name] = [round(b - a, 12) for a, b in
                                                   zip(o.translation(0.0), o.translation(t))]
            continue
        q = o.turn(t)
        q = q if q[0] >= 0.0 else tuple(-x for x in q)
        out["obstacle_translation"][o.name] = [round(x, 12) for x in o.pose(t)[1]]
        out.setdefault("obstacle_rotation", {})[o.name] = [round(x, 12) + 0.0 for x in q]
        out.setdefault("obstacle_rotate", {})[o.name] = [round(x, 9) + 0.0  # no -0.0
                                                         for x in euler_from_quat(q)]
    return out
