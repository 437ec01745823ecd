"""Surface meshes of the fluid: splashsurf (pysplashsurf, the `surface` extra) on a frame's
particles -> surface_NNNN.ply, a triangle mesh with vertex normals and the fluid velocity
interpolated to its vertices.

Lengths are in particle radii (half the spacing), as splashsurf takes them. pysplashsurf is
imported inside `reconstruct` only. Its meshes are not bit-for-bit repeatable (its hash maps
and parallel sums order vertices and round normals differently from run to run), so a
surface's SHA-256 in the manifest says the file is intact, not that another run matches it;
`pbf verify` compares only the frames.
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..io.ply import write_atomic
from ..scene.schema import Surface
from .run_folder import Frame, LookError, Run

# Post-processing as splashsurf recommends for SPH fluids (its README's dam break): weighted
# Laplacian smoothing, marching-cubes cleanup, smoothed area-weighted normals.
PIPELINE = dict(mesh_cleanup=True, mesh_smoothing_weights=True, mesh_smoothing_iters=25,
                normals_smoothing_iters=10, compute_normals=True, subdomain_grid=True)


def surface_name(index: int) -> str:
    return f"surface_{index:04d}.ply"


@dataclass
class Mesh:
    vertices: np.ndarray  # (V, 3) float32
    faces: np.ndarray  # (F, 3) int64
    normals: np.ndarray  # (V, 3) float32
    velocity: np.ndarray | None  # (V, 3) float32, or None when the frame has no velocity


def reconstruct(frame: Frame, spacing: float, settings: Surface,
                rest_density: float = 1000.0) -> Mesh:
    import pysplashsurf

    p = np.ascontiguousarray(frame.positions, dtype=np.float32)
    a = frame.attributes
    has_v = all(k in a for k in ("vx", "vy", "vz"))
    attrs = {}
    if has_v:
        attrs["velocity"] = np.ascontiguousarray(
            np.stack([a["vx"], a["vy"], a["vz"]], axis=1), dtype=np.float32)
    mesh, _ = pysplashsurf.reconstruction_pipeline(
        p, attributes_to_interpolate=attrs or None, particle_radius=0.5 * spacing,
        rest_density=rest_density, smoothing_length=settings.smoothing_length,
        cube_size=settings.cube_size, iso_surface_threshold=settings.iso, **PIPELINE)
    pa = mesh.point_attributes
    v = np.asarray(mesh.mesh.vertices, dtype=np.float32).reshape(-1, 3)
    f = np.asarray(mesh.mesh.triangles, dtype=np.int64).reshape(-1, 3)
    n = np.asarray(pa["normals"], dtype=np.float32).reshape(-1, 3) if "normals" in pa \
        else np.zeros_like(v)
    vel = np.asarray(pa["velocity"], dtype=np.float32).reshape(-1, 3) \
        if has_v and "velocity" in pa else None
    return Mesh(v, f, n, vel)


def encode_surface(mesh: Mesh) -> bytes:
    """Binary PLY by trimesh: x y z, nx ny nz, then vx vy vz (float32) per vertex, and
    triangles; what Blender's and Houdini's PLY readers take."""
    import trimesh

    # Normals as the plain properties nx ny nz (the names both readers take as normals), so
    # that an empty mesh has the same header as any other.
    attrs = {f"n{axis}": np.ascontiguousarray(mesh.normals[:, k]) for k, axis in enumerate("xyz")}
    if mesh.velocity is not None:
        attrs.update({f"v{axis}": np.ascontiguousarray(mesh.velocity[:, k])
                      for k, axis in enumerate("xyz")})
    tm = trimesh.Trimesh(vertices=mesh.vertices, faces=mesh.faces, vertex_attributes=attrs,
                         process=False)
    return tm.export(file_type="ply", encoding="binary", vertex_normal=False)


class SurfaceWriter:
    """One frame in, surface_NNNN.ply beside it; returns the manifest keys for the frame."""

    def __init__(self, run: Run, settings: Surface):
        if run.dim != 3:
            raise LookError(f"{run.directory}: a {run.dim}D run has no surface (surfaces are 3D)")
        self.run, self.settings = run, settings

    def write(self, entry: dict) -> dict:
        t0 = time.perf_counter()
        frame = self.run.read(entry)
        mesh = reconstruct(frame, self.run.spacing, self.settings, self.run.rest_density)
        data = encode_surface(mesh)
        name = surface_name(int(entry["frame"]))
        write_atomic(self.run.directory / name, data)
        return {"surface": name, "surface_sha256": hashlib.sha256(data).hexdigest(),
                "surface_triangles": int(len(mesh.faces)),
                "surface_seconds": round(time.perf_counter() - t0, 6)}


def settings_of(run: Run) -> Surface:
    """The run's own [output] surface settings, or the defaults."""
    s = (run.scene.get("output") or {}).get("surface")
    return Surface(**s) if s else Surface()


class RunSurfaces:
    """`[output] surface` during `pbf run`: a surface beside every frame as it is written."""

    def __init__(self, out: Path, settings: Surface):
        self.out, self.settings = Path(out), settings

    def __call__(self, entry: dict, header: dict) -> dict:
        run = Run(self.out, {**header, "frames": [entry]})
        return SurfaceWriter(run, self.settings).write(entry)


def surface_run(directory: str | Path, frames: str | None, every: int, settings: Surface | None,
                progress=None) -> list[dict]:
    """`pbf surface DIR`: surfaces for chosen frames of a run, listed in its manifest (taken
    under the folder's lock, so a job still writing there is not raced)."""
    from ..io.lock import LockHeld, OutputLock
    from ..io.manifest import Manifest

    run = Run.open(directory)
    writer = SurfaceWriter(run, settings or settings_of(run))
    entries = run.select(frames, every)
    lock = OutputLock(run.directory)
    try:
        lock.acquire()
    except LockHeld as e:
        raise LookError(str(e)) from None
    try:
        fresh = Run.open(run.directory)  # re-read under the lock
        header = {k: v for k, v in fresh.manifest.items() if k != "frames"}
        manifest = Manifest(run.directory, header, fresh.manifest["frames"])
        by_frame = {e["frame"]: e for e in manifest.data["frames"]}
        done = []
        for e in entries:
            current = by_frame.get(e["frame"])
            if current is None:
                continue
            current.update(writer.write(current))
            manifest.write()
            done.append(current)
            if progress is not None:
                progress(current)
        return done
    finally:
        lock.release()
