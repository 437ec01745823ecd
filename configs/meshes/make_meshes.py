"""Writes the bundled scenes' meshes with trimesh (deterministic; rerun to regenerate):

    .venv/bin/python configs/meshes/make_meshes.py

- rock.ply: a lumpy closed rock, 0.3 m across (an icosphere with its radius modulated by a few
  fixed harmonics), the obstacle of configs/obstacle_3d.toml;
- torus.ply: a closed torus (major radius 0.12 m, minor 0.05 m), the fluid shape of
  configs/fill_3d.toml;
- paddle_wheel.ply: four blades in a cross about the z axis (0.1625 m from the axis to a tip, a
  blade 0.025 m thick and 0.3 m wide in z), the turning obstacle of configs/paddle_3d.toml;
- glass.ply: a tumbler (outer radius 0.1 m, height 0.16 m, walls and bottom 0.02 m thick,
  standing on y = 0 about the y axis), and spout.ply: a tap's spout (a tube of bore radius
  0.03 m, walls 0.015 m, 0.1 m long, its mouth at y = 0), the obstacles of
  configs/pour_3d.toml;
- cylinder.ply: a vertical post (radius 0.05 m, 0.28 m tall, its base at y = 0), the obstacle
  of configs/channel_3d.toml.

`make_meshes.py glass.ply spout.ply` writes only those (others' bytes stay as committed).
"""

import sys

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


def paddle_wheel(reach: float = 0.1625, thick: float = 0.025,
                 width: float = 0.3) -> trimesh.Trimesh:
    """The cross-shaped outline (12 corners) in x-y extruded along z: a closed prism whose caps
    are its centre square and four arm rectangles, sharing the square's corners."""
    a, r = thick / 2, reach
    outline = [(a, -a), (r, -a), (r, a), (a, a), (a, r), (-a, r), (-a, a), (-r, a), (-r, -a),
               (-a, -a), (-a, -r), (a, -r)]  # counter-clockwise
    caps = [(0, 3, 6), (0, 6, 9)]  # the centre square (corners 0, 3, 6, 9), then each arm
    for k in range(4):
        caps += [(3 * k, 3 * k + 1, 3 * k + 2), (3 * k, 3 * k + 2, (3 * k + 3) % 12)]
    n = len(outline)
    v = [(x, y, -width / 2) for x, y in outline] + [(x, y, width / 2) for x, y in outline]
    faces = [(c[0], c[2], c[1]) for c in caps] + [(i + n, j + n, k + n) for i, j, k in caps]
    for i in range(n):
        j = (i + 1) % n
        faces += [(i, j, j + n), (i, j + n, i + n)]
    return trimesh.Trimesh(np.array(v), np.array(faces), process=False)


def _about_y(profile, sections: int = 48) -> trimesh.Trimesh:
    """The closed solid swept by a (radius, height) profile about the y axis."""
    mesh = trimesh.creation.revolve(np.asarray(profile, dtype=np.float64), sections=sections)
    turn = trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0])  # z up -> y up
    mesh.apply_transform(turn)
    return mesh


def glass(radius: float = 0.1, height: float = 0.16, wall: float = 0.02) -> trimesh.Trimesh:
    return _about_y([(0.0, 0.0), (radius, 0.0), (radius, height), (radius - wall, height),
                     (radius - wall, wall), (0.0, wall)])


def spout(bore: float = 0.03, wall: float = 0.015, length: float = 0.1) -> trimesh.Trimesh:
    r_in, r_out = bore, bore + wall
    return _about_y([(r_in, 0.0), (r_out, 0.0), (r_out, length), (r_in, length), (r_in, 0.0)])


def cylinder(radius: float = 0.05, height: float = 0.28) -> trimesh.Trimesh:
    return _about_y([(0.0, 0.0), (radius, 0.0), (radius, height), (0.0, height)])


if __name__ == "__main__":
    meshes = (("rock.ply", rock), ("torus.ply", torus), ("paddle_wheel.ply", paddle_wheel),
              ("glass.ply", glass), ("spout.ply", spout), ("cylinder.ply", cylinder))
    wanted = set(sys.argv[1:]) or {name for name, _ in meshes}
    for name, make in meshes:
        if name not in wanted:
            continue
        mesh = make()
        assert mesh.is_watertight, name
        (HERE / name).write_bytes(mesh.export(file_type="ply", encoding="binary"))
        print(name, len(mesh.faces), "triangles", mesh.bounds.tolist())
