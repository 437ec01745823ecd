"""`pbf run` end to end (2D and 3D), the manifest, stdout discipline, the help and version
commands, a light `import pbf_cli.commands`, and memory that follows the particle count."""

import hashlib
import json
import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import trimesh
from click.testing import CliRunner

import pbf_cli
from pbf_cli.commands import main
from pbf_cli.geometry.seeding import plan_layout, seed_positions
from pbf_cli.scene.parse import load_scene

from batch_helpers import pbf, write_scene
from tiny_scenes import TINY_2D, TINY_3D, to_toml

ROOT = Path(__file__).resolve().parent.parent


def _vertex(path):
    loaded = trimesh.load(str(path), file_type="ply", process=False)
    return loaded.metadata["_ply_raw"]["vertex"]["data"]


def _jsonable(x):
    return json.loads(json.dumps(x))


def _listing(out: Path) -> list[str]:
    """Frames, manifest and anything else of the user's; not the resume checkpoint, and never a
    temporary file."""
    names = sorted(os.listdir(out))
    assert not [n for n in names if ".tmp" in n or n.startswith(".")], names
    return [n for n in names if n != "checkpoint"]


@pytest.mark.parametrize("base", [TINY_2D, TINY_3D], ids=["2d", "3d"])
def test_run_end_to_end(tmp_path, base):
    scene_path = tmp_path / "tiny.toml"
    scene_path.write_text(to_toml(base))
    out = tmp_path / "out" / "frames"  # parents are created
    result = CliRunner().invoke(main, ["run", str(scene_path), "--out", str(out)])
    assert result.exit_code == 0, result.output

    sc = load_scene(scene_path)
    frames = sc.scene.frames
    assert _listing(out) == [f"frame_{i:04d}.ply" for i in range(frames + 1)] + ["manifest.json"]

    m = json.loads((out / "manifest.json").read_text())
    assert m["pbf_version"] == pbf_cli.__version__
    assert m["dimension"] == sc.dim
    assert m["particles"] == plan_layout(sc).particles == (200 if sc.dim == 2 else 600)
    assert m["scene"] == _jsonable(sc.to_dict())  # the scene as loaded, defaults resolved
    assert m["scene"]["solver"]["kernel_ratio"] == sc.solver.kernel_ratio  # a default
    text = scene_path.read_bytes()
    assert m["scene_sha256"] in (sc.physics_hash(), hashlib.sha256(text).hexdigest())
    assert len(m["frames"]) == frames + 1
    for i, entry in enumerate(m["frames"]):
        path = out / entry["file"]
        assert entry["file"] == f"frame_{i:04d}.ply"
        assert entry["time"] == pytest.approx(i / sc.scene.fps)
        assert entry["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
        assert entry["wall_seconds"] >= 0.0
        mean, peak = entry["mean_density_ratio"], entry["max_density_ratio"]
        assert math.isfinite(mean) and math.isfinite(peak) and 0.5 < mean <= peak < 1.5

    lo, hi = np.array(sc.domain.min), np.array(sc.domain.max)
    seeded, _ = seed_positions(sc, plan_layout(sc))
    for i in range(frames + 1):
        v = _vertex(out / f"frame_{i:04d}.ply")
        assert list(v.dtype.names) == ["x", "y", "z", "vx", "vy", "vz", "density", "id"]
        pos = np.column_stack([v["x"], v["y"], v["z"]])
        assert len(pos) == m["particles"]
        assert np.isfinite(pos).all()
        assert (pos[:, :sc.dim] >= lo - 1e-6).all() and (pos[:, :sc.dim] <= hi + 1e-6).all()
        if sc.dim == 2:
            assert (v["z"] == 0).all() and (v["vz"] == 0).all()
        assert sorted(v["id"].tolist()) == list(range(m["particles"]))
        density = v["density"] / sc.fluid.rest_density
        assert density.mean() == pytest.approx(m["frames"][i]["mean_density_ratio"], rel=1e-5)
        if i == 0:  # the initial state is the seeded lattice, at rest
            order = np.argsort(v["id"])
            assert np.allclose(pos[order, :sc.dim], seeded, atol=1e-6)
            assert (v["vx"] == 0).all() and (v["vy"] == 0).all()

    # stdout holds the closing line only; progress (one line per frame off a terminal) on stderr.
    assert result.stdout.splitlines() == [result.stdout.strip()]
    closing = result.stdout.strip()
    assert closing.startswith(f"wrote {frames + 1} frames of {m['particles']} particles")
    assert "substeps" in closing and "Taichi" not in result.stdout
    progress = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(progress) == frames
    assert all(line.startswith(f"frame {i + 1}/{frames}") for i, line in enumerate(progress))


def test_quiet_frames_override_and_overwrite(tmp_path):
    scene_path = tmp_path / "tiny.toml"
    scene_path.write_text(to_toml(TINY_2D))
    out = tmp_path / "out"
    runner = CliRunner()
    result = runner.invoke(main, ["run", str(scene_path), "--out", str(out), "--frames", "1",
                                  "--quiet"])
    assert result.exit_code == 0, result.output
    assert result.stdout == "" and result.stderr == ""
    assert _listing(out) == ["frame_0000.ply", "frame_0001.ply", "manifest.json"]
    (out / "frame_0009.ply").write_bytes(b"stale, from a longer run")
    (out / "notes.txt").write_text("the user's")
    refused = runner.invoke(main, ["run", str(scene_path), "--out", str(out), "--frames", "1"])
    assert refused.exit_code == 2
    result = runner.invoke(main, ["run", str(scene_path), "--out", str(out), "--frames", "2",
                                  "--quiet", "--overwrite"])
    assert result.exit_code == 0, result.output
    assert _listing(out) == ["frame_0000.ply", "frame_0001.ply", "frame_0002.ply",
                             "manifest.json", "notes.txt"]
    assert (out / "notes.txt").read_text() == "the user's"
    m = json.loads((out / "manifest.json").read_text())
    assert [e["file"] for e in m["frames"]] == ["frame_0000.ply", "frame_0001.ply",
                                                "frame_0002.ply"]


# --------------------------------------------------------------------------- help and version


def test_help_and_version():
    runner = CliRunner()
    result = runner.invoke(main, ["--help"])
    assert result.exit_code == 0 and "run" in result.output and "validate" in result.output
    result = runner.invoke(main, ["run", "--help"])
    assert result.exit_code == 0
    for option in ("--out", "--frames", "--arch", "--threads", "--overwrite", "--quiet"):
        assert option in result.output
    result = runner.invoke(main, ["validate", "--help"])
    assert result.exit_code == 0 and "SCENE" in result.output
    result = runner.invoke(main, ["--version"])
    assert result.exit_code == 0 and pbf_cli.__version__ in result.output


def _python(code: str, *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code), *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


def test_console_script_and_module_agree_on_the_version():
    from importlib.metadata import version

    proc = subprocess.run([sys.executable, "-m", "pbf_cli", "--version"], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert pbf_cli.__version__ in proc.stdout and version("pbf") == pbf_cli.__version__


def test_cli_import_and_validate_do_not_import_taichi():
    proc = _python("""
        import sys
        import pbf_cli.commands
        assert "taichi" not in sys.modules, "import pbf_cli.commands pulled in taichi"
        from pbf_cli.commands import main
        try:
            main(["validate", sys.argv[1]], standalone_mode=False)
        finally:
            sys.stdout.flush()
        assert "taichi" not in sys.modules, "pbf validate pulled in taichi"
        print("light")
    """, str(ROOT / "configs" / "paper_3d.toml"))
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().endswith("light")


# --------------------------------------------------------------------------- memory


def test_sparse_scene_in_a_100m_domain_runs_in_modest_memory(tmp_path):
    """2500 particles in a 100 m cube: the grid is hashed, so memory follows the count (a linear
    cell index would need ~1e9 cells here)."""
    scene_path = tmp_path / "sparse.toml"
    scene_path.write_text(to_toml({
        "scene": {"name": "sparse", "dimension": 3, "frames": 1, "fps": 30},
        "domain": {"min": [0.0, 0.0, 0.0], "max": [100.0, 100.0, 100.0]},
        "fluid": {"particles": 2500, "block": [{"min": [0.0, 0.0, 0.0], "max": [0.4, 0.8, 0.6]}]},
        "solver": {"substeps": 4, "iterations": 4},
    }))
    summary = CliRunner().invoke(main, ["validate", str(scene_path)])
    assert summary.exit_code == 0, summary.output
    memory = [line for line in summary.stdout.splitlines() if line.startswith("memory:")]
    assert memory and int(memory[0].split()[2]) < 1024  # "memory: about N MiB"

    out = tmp_path / "out"
    proc = _python("""
        import resource, sys
        from pbf_cli.commands import main
        main(["run", sys.argv[1], "--out", sys.argv[2], "--quiet"], standalone_mode=False)
        print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)  # KiB on Linux
    """, str(scene_path), str(out), timeout=300)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 1, proc.stdout  # --quiet: nothing of Taichi's reaches real stdout
    peak_kib = int(lines[0])
    assert peak_kib < 1024 * 1024, f"peak RSS {peak_kib / 1024:.0f} MiB"
    assert _listing(out) == ["frame_0000.ply", "frame_0001.ply", "manifest.json"]


def test_a_thread_count_past_the_cpus_is_clamped_with_one_warning(tmp_path):
    """Taichi would try to start every thread asked for (--threads 100000000 hung it)."""
    from pbf_cli.sim.backend import usable_threads

    n, message = usable_threads(100_000_000)
    assert 1 <= n < 100_000_000 and message.startswith("--threads 100000000:")
    assert usable_threads(1) == (1, None)
    r = pbf("run", write_scene(tmp_path / "s.toml", TINY_2D, **{"scene.frames": 1}),
            "--out", tmp_path / "out", "--threads", "100000000")
    assert r.exit_code == 0, r.stderr
    assert r.stderr.count(f"warning: --threads 100000000: this machine runs {n} at once") == 1
