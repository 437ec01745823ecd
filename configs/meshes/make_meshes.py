"""Writes the bundled scenes' meshes with trimesh (deterministic; rerun to regenerate):

    .venv/bin/python configs/meshes/make_meshes.py

- rock.ply: a lumpy closed rock, 0.3 m across (an icosphere with its radius modulated by a few
  fixed harmonics), the obstacle of configs/obstacle_3d.toml;
- torus.ply: a closed torus (major radius 0.12 m, minor 0.05 m), the fluid shape of
  configs/fill_3d.toml.
"""

from pathlib import Path

import numpy as np
import trimesh

HERE = Path(__file__).resolve().parent


def rock() -> trimesh.Trimesh:
    ball = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    v = ball.vertices
    x, y, z = v[:, 0], v[:, 1], v[:, 2]
    r = 1.0 + 0.12 * np.sin(3 * x + 1.0) * np.cos(2 * y) + 0.08 * np.sin(4 * z + 2 * x) \
        - 0.1 * np.clip(-y, 0, None) ** 2
    verts = v * r[:, None] * np.array([0.15, 0.11, 0.13])
    return trimesh.Trimesh(np.round(verts, 6), ball.faces, process=False)


def torus() -> trimesh.Trimesh:
    return trimesh.creation.torus(major_radius=0.12, minor_radius=0.05, major_sections=32,
                                  minor_sections=16)


if __name__ == "__main__":
    for name, mesh in (("rock.ply", rock()), ("torus.ply", torus())):
        assert mesh.is_watertight, name
        (HERE / name).write_bytes(mesh.export(file_type="ply", encoding="binary"))
        print(name, len(mesh.faces), "triangles", mesh.bounds.tolist())
