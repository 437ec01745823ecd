"""PLY frames: the layout Blender and Houdini read, round-tripped through trimesh, repeatable
byte for byte, written atomically."""

import hashlib
import os

import numpy as np
import pytest
import trimesh

from pbf_cli.io import ply
from pbf_cli.io.ply import PlyExporter, encode_ply, frame_name, read_ply, write_atomic

ALL = ("velocity", "density", "id")


def _state(n, dim, seed=0):
    rng = np.random.default_rng(seed)
    return {
        "positions": rng.uniform(-1.0, 2.0, size=(n, dim)).astype(np.float32),
        "velocities": rng.normal(size=(n, dim)).astype(np.float32),
        "density_ratio": rng.uniform(0.9, 1.1, size=n).astype(np.float32),
    }


def _load_vertex(path):
    """Read back with trimesh itself (not our helper): the vertex element's structured array."""
    loaded = trimesh.load(str(path), file_type="ply", process=False)
    return loaded, loaded.metadata["_ply_raw"]["vertex"]["data"]


def _header(path) -> list[str]:
    data = path.read_bytes()
    end = data.index(b"end_header\n")
    return data[:end].decode("ascii").splitlines()


@pytest.mark.parametrize("dim", [2, 3])
def test_round_trip_names_dtypes_values(tmp_path, dim):
    state = _state(257, dim)
    name, digest = PlyExporter(tmp_path, dim, ALL, rest_density=1000.0).write(7, state)
    path = tmp_path / name
    assert name == "frame_0007.ply"
    assert digest == hashlib.sha256(path.read_bytes()).hexdigest()

    loaded, v = _load_vertex(path)
    assert list(v.dtype.names) == ["x", "y", "z", "vx", "vy", "vz", "density", "id"]
    for prop in ("x", "y", "z", "vx", "vy", "vz", "density"):
        assert v.dtype[prop] == np.dtype("<f4"), prop
    assert v.dtype["id"] == np.dtype("<i4")
    assert len(v) == 257 and len(loaded.vertices) == 257

    for a, axis in enumerate("xyz"):
        expected_x = state["positions"][:, a] if a < dim else np.zeros(257, np.float32)
        expected_v = state["velocities"][:, a] if a < dim else np.zeros(257, np.float32)
        assert np.array_equal(v[axis], expected_x), axis
        assert np.array_equal(v[f"v{axis}"], expected_v), axis
    assert np.array_equal(v["density"], (state["density_ratio"] * 1000.0).astype(np.float32))
    assert np.array_equal(v["id"], np.arange(257, dtype=np.int32))
    # trimesh's own vertex array agrees, and so does our reader.
    assert np.allclose(loaded.vertices[:, :dim], state["positions"])
    back = read_ply(path)
    assert list(back) == list(v.dtype.names) and np.array_equal(back["vx"], v["vx"])


def test_header_is_binary_little_endian_with_plain_scalar_properties(tmp_path):
    name, _ = PlyExporter(tmp_path, 3, ALL, 1000.0).write(0, _state(10, 3))
    header = _header(tmp_path / name)
    assert header[0] == "ply" and header[1] == "format binary_little_endian 1.0"
    vertex = header.index("element vertex 10")
    props = []
    for line in header[vertex + 1:]:
        if not line.startswith("property"):
            break
        props.append(line)
    assert props == ["property float x", "property float y", "property float z",
                     "property float vx", "property float vy", "property float vz",
                     "property float density", "property int id"]
    # Nothing that varies between runs: no timestamps, only trimesh's fixed comment.
    assert all("comment" not in line or "trimesh" in line for line in header)


@pytest.mark.parametrize("attributes, names", [
    ((), ["x", "y", "z"]),
    (("density",), ["x", "y", "z", "density"]),
    (("id", "velocity"), ["x", "y", "z", "id", "vx", "vy", "vz"]),
])
def test_only_the_asked_attributes_are_written(tmp_path, attributes, names):
    name, _ = PlyExporter(tmp_path, 3, attributes, 1000.0).write(0, _state(5, 3))
    _, v = _load_vertex(tmp_path / name)
    assert list(v.dtype.names) == names


def test_same_state_gives_identical_bytes(tmp_path):
    state = _state(300, 3, seed=4)
    a_dir, b_dir = tmp_path / "a", tmp_path / "b"
    a_dir.mkdir()
    b_dir.mkdir()
    _, a_digest = PlyExporter(a_dir, 3, ALL, 1000.0).write(1, state)
    _, b_digest = PlyExporter(b_dir, 3, ALL, 1000.0).write(1, {k: v.copy() for k, v in
                                                               state.items()})
    a, b = (a_dir / "frame_0001.ply").read_bytes(), (b_dir / "frame_0001.ply").read_bytes()
    assert a == b and a_digest == b_digest
    other = dict(state, density_ratio=state["density_ratio"] + np.float32(1e-3))
    _, c_digest = PlyExporter(b_dir, 3, ALL, 1000.0).write(2, other)
    assert c_digest != a_digest


def test_encode_accepts_float64_and_writes_float32():
    pos = np.array([[0.1, 0.2], [0.3, 0.4]], dtype=np.float64)
    data = encode_ply(pos, {"density": np.array([1000.0, 999.0], dtype=np.float32)})
    header, body = data.split(b"end_header\n", 1)
    assert b"property float x" in header and b"property double" not in header
    # 2 vertices x (3 + 1) float32, then an empty face element: nothing else in the body.
    assert len(body) == 2 * 4 * 4
    assert np.array_equal(np.frombuffer(body, "<f4").reshape(2, 4)[:, :2],
                          pos.astype(np.float32))


def test_frame_names():
    assert frame_name(0) == "frame_0000.ply" and frame_name(42) == "frame_0042.ply"
    assert frame_name(12345) == "frame_12345.ply"


def test_atomic_write_leaves_no_temporary_file(tmp_path):
    exporter = PlyExporter(tmp_path, 2, ALL, 1000.0)
    for i in range(3):
        exporter.write(i, _state(20, 2, seed=i))
    assert sorted(os.listdir(tmp_path)) == ["frame_0000.ply", "frame_0001.ply", "frame_0002.ply"]


def test_failed_write_keeps_the_old_frame_and_no_temporary(tmp_path, monkeypatch):
    target = tmp_path / "frame_0000.ply"
    target.write_bytes(b"the previous, complete frame")

    def refuse(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(ply.os, "replace", refuse)
    with pytest.raises(OSError):
        write_atomic(target, b"a new frame")
    assert target.read_bytes() == b"the previous, complete frame"
    assert os.listdir(tmp_path) == ["frame_0000.ply"]


def test_write_goes_through_a_temporary_in_the_same_folder(tmp_path, monkeypatch):
    """The data lands under another name first and is renamed into place."""
    seen = []
    real_replace = os.replace

    def spy(src, dst):
        seen.append((os.path.dirname(os.fspath(src)), os.path.basename(os.fspath(src)),
                     os.path.exists(dst)))
        real_replace(src, dst)

    monkeypatch.setattr(ply.os, "replace", spy)
    write_atomic(tmp_path / "frame_0003.ply", b"data")
    assert len(seen) == 1
    folder, tmp_name, existed = seen[0]
    assert folder == str(tmp_path) and tmp_name != "frame_0003.ply" and not existed
    assert not tmp_name.startswith("frame_")  # a reader globbing frame_*.ply never sees it
    assert (tmp_path / "frame_0003.ply").read_bytes() == b"data"
