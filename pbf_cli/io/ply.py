"""PLY point-cloud frames written with trimesh, atomically, byte-for-byte repeatable.

Layout: binary little-endian, `vertex` element with float32 x y z (z = 0 in 2D), then float32
vx vy vz ("velocity"), float32 density ("density": rho in kg/m^3), int32 id ("id"); trimesh adds
an empty `face` element and a fixed comment line, both harmless to Houdini and Blender.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import BinaryIO, Callable

import numpy as np
import trimesh


def frame_name(index: int) -> str:
    return f"frame_{index:04d}.ply"


def encode_ply(positions: np.ndarray, attributes: dict[str, np.ndarray]) -> bytes:
    """positions (N, 2 or 3); attributes name -> (N,) array, written in the order given."""
    n = positions.shape[0]
    vertices = np.zeros((n, 3), dtype=np.float32)
    vertices[:, : positions.shape[1]] = positions
    mesh = trimesh.Trimesh(vertices=vertices, faces=np.zeros((0, 3), dtype=np.int64),
                           vertex_attributes={k: np.ascontiguousarray(v) for k, v in
                                              attributes.items()}, process=False)
    return mesh.export(file_type="ply", encoding="binary")


def fsync_dir(d: Path) -> None:
    """Make a rename (or a new file) in folder d durable: fsync the folder itself."""
    try:
        fd = os.open(d, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_atomic(path: Path, data: bytes | Callable[[BinaryIO], None]) -> None:
    """Write to a temporary name in the same folder, fsync, rename, fsync the folder: never a
    truncated file, and the rename survives a power cut.

    `data` is the bytes, or a function that writes them to the open file (np.savez)."""
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            if callable(data):
                data(f)
            else:
                f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)


class PlyExporter:
    """The exporter interface the runner sees: write(frame index, state) -> (name, sha256)."""

    def __init__(self, directory: Path, dim: int, attributes: tuple[str, ...], rest_density: float):
        self.directory, self.dim = Path(directory), dim
        self.attributes, self.rest_density = attributes, rest_density

    def encode(self, state: dict[str, np.ndarray]) -> bytes:
        attrs: dict[str, np.ndarray] = {}
        for name in self.attributes:
            if name == "velocity":
                v = state["velocities"]
                for a, axis in enumerate("xyz"):
                    attrs[f"v{axis}"] = (v[:, a] if a < self.dim else np.zeros(len(v))).astype(np.float32)
            elif name == "density":
                attrs["density"] = (state["density_ratio"] * self.rest_density).astype(np.float32)
            elif name == "id":
                ids = state.get("ids")  # a changing count carries its own (sorted, stable)
                attrs["id"] = (np.arange(len(state["positions"]), dtype=np.int32) if ids is None
                               else np.asarray(ids, dtype=np.int32))
        return encode_ply(state["positions"], attrs)

    def write(self, index: int, state: dict[str, np.ndarray]) -> tuple[str, str]:
        data = self.encode(state)
        name = frame_name(index)
        write_atomic(self.directory / name, data)
        return name, hashlib.sha256(data).hexdigest()


def read_ply(path: str | Path) -> dict[str, np.ndarray]:
    """Read a frame back with trimesh: property name -> array, in file order and dtype."""
    cloud = trimesh.load(str(path), file_type="ply", process=False)
    data = cloud.metadata["_ply_raw"]["vertex"]["data"]
    return {name: np.asarray(data[name]) for name in data.dtype.names}
