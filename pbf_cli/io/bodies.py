"""The rigid bodies of a run, for the artist (issue 25): `bodies/NAME.ply` once, in the body's
own frame (centre of mass at the origin, axes as at t = 0 with its `rotate` undone), and
`bodies.csv`, one row per body and frame with the pose and velocities that each frame's manifest
entry also holds under `bodies`: in frame f the body is R(q) x_file + p of the file's vertices
x_file (q the unit quaternion [w, x, y, z], p the centre of mass). 2D bodies are extruded by
+-0.5 m in z, as obstacles are."""

from __future__ import annotations

import io
from pathlib import Path

from ..scene.schema import Scene
from .manifest import sha256_file
from .ply import write_atomic

BODY_DIR = "bodies"
CSV = "bodies.csv"
COLUMNS = ("frame", "time", "body", "x", "y", "z", "qw", "qx", "qy", "qz", "vx", "vy", "vz",
           "wx", "wy", "wz")


def write_bodies(out: Path, scene: Scene) -> list[dict]:
    """Write each body's surface once; returns the manifest's `bodies` list."""
    if not scene.bodies:
        return []
    from ..geometry.bodies import body_frame_ply, mass_properties
    from ..geometry.solids import build_solid, rotation
    from ..scene.bodies import body_mass

    folder = Path(out) / BODY_DIR
    folder.mkdir(exist_ok=True)
    listed = []
    for k, b in enumerate(scene.bodies):
        solid = build_solid(b.shape, scene.dim, scene.source, f"body[{k}]")
        props = mass_properties(solid)
        path = folder / f"{b.name}.ply"
        write_atomic(path, body_frame_ply(solid, props.centre, rotation(scene.dim, b.shape.rotate)))
        mass = body_mass(b, props.volume)
        listed.append({"name": b.name, "file": f"{BODY_DIR}/{path.name}", "shape": b.shape.kind,
                       "sha256": sha256_file(path), "mass": mass, "volume": props.volume,
                       "density": mass / props.volume,
                       "centre_of_mass_at_0": list(props.centre),
                       "inertia_at_0": [[x * mass / props.volume for x in row]
                                        for row in props.inertia]})
    return listed


def write_csv(out: Path, frames: list[dict]) -> None:
    """bodies.csv from the manifest's frame entries (rewritten whole: resumes and chunks)."""
    buf = io.StringIO()
    buf.write(",".join(COLUMNS) + "\n")
    for e in sorted(frames, key=lambda e: e["frame"]):
        for name, b in sorted(e.get("bodies", {}).items()):
            p = list(b["position"]) + [0.0] * (3 - len(b["position"]))
            v = list(b["velocity"]) + [0.0] * (3 - len(b["velocity"]))
            row = [e["frame"], repr(e["time"]), name, *p, *b["orientation"], *v,
                   *b["angular_velocity"]]
            buf.write(",".join(str(x) for x in row) + "\n")
    write_atomic(Path(out) / CSV, buf.getvalue().encode())
