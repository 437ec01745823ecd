"""Frames byte-identical across x86-64 CPU models (issue 23; docs/portability.md).

QEMU's user mode runs the whole Python process under an emulated CPU, so Taichi's LLVM compiles
the kernels for that CPU: `-cpu Nehalem` (SSE4.2: 128-bit vectors, no AVX, no FMA) and `-cpu
Haswell` (AVX2, FMA) against the machine's own. Small scenes that switch every optional feature
on between them, two frames each (emulation is ~50x slower); every run gets its own empty
Taichi offline cache, so none reuses code compiled for another CPU. Skipped where qemu-x86_64 is
missing (Debian: apt-get install qemu-user).
"""

from __future__ import annotations

import functools
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from tiny_scenes import to_toml

ROOT = Path(__file__).resolve().parents[1]
QEMU = shutil.which("qemu-x86_64")
CPUS = ("Nehalem", "Haswell")

# 3D, 288 particles: the error target with every lever (peak bound, Chebyshev, reused
# denominators, the coarse correction), s_corr, XSPH, vorticity, wall friction and the pusher.
LEVERS_3D = {
    "scene": {"name": "levers_3d", "dimension": 3, "frames": 2, "fps": 60, "seed": 0},
    "domain": {"min": [0.0, 0.0, 0.0], "max": [0.36, 0.3, 0.24]},
    "fluid": {"spacing": 0.03, "rest_density": 1000.0,
              "block": [{"min": [0.0, 0.0, 0.0], "max": [0.24, 0.24, 0.12]}]},
    "solver": {"substeps": 2, "max_density_error": 0.002, "max_peak_error": 0.02,
               "chebyshev_rho": 0.9, "reuse_denominators": True, "coarse_correction": True,
               "cfl": 0.4, "gravity": [0.0, -9.81, 0.0],
               "tensile": {"k": 0.1, "n": 4, "dq": 0.2}, "viscosity": {"c": 0.01},
               "vorticity": {"epsilon": 0.0002}, "wall_friction": {"c_f": 0.01}},
    "pusher": {"wall": "x+", "keyframes": [[0.0, 0.36], [0.25, 0.3], [0.5, 0.36]], "repeat": True},
    "output": {"attributes": ["velocity", "density", "id"]},
}

# 3D with a mesh obstacle (rotated: the host-side transform, the closed-mesh test and the
# signed-distance table), a rotated box spinning about a pivot, a box turned by keyframes
# (slerp), and an oscillating pusher (a sine on the host), in fixed mode.
OBSTACLES_3D = {
    "scene": {"name": "obstacles_3d", "dimension": 3, "frames": 2, "fps": 60, "seed": 0},
    "domain": {"min": [0.0, 0.0, 0.0], "max": [0.6, 0.3, 0.3]},
    "fluid": {"spacing": 0.03, "rest_density": 1000.0,
              "block": [{"min": [0.06, 0.0, 0.0], "max": [0.24, 0.24, 0.3]}]},
    "solver": {"substeps": 2, "iterations": 3, "gravity": [0.0, -9.81, 0.0]},
    "obstacle": [{"name": "rock", "mesh": str(ROOT / "configs/meshes/rock.ply"), "scale": 0.5,
                  "rotate": [10.0, 30.0, 0.0], "translate": [0.4, 0.06, 0.15]},
                 {"name": "plank", "box": {"min": [-0.05, -0.01, -0.1], "max": [0.05, 0.01, 0.1]},
                  "rotate": [0.0, 20.0, 35.0], "translate": [0.5, 0.17, 0.15],
                  "angular_velocity": [0.0, 4.0, 3.0], "pivot": [0.5, 0.17, 0.15]},
                 {"name": "gate", "box": {"min": [-0.01, -0.04, -0.04], "max": [0.01, 0.04, 0.04]},
                  "keyframes": [[0.0, [0.3, 0.2, 0.1], [0.0, 0.0, 0.0]],
                                [0.05, [0.3, 0.2, 0.1], [30.0, 50.0, 20.0]]]}],
    "pusher": {"wall": "x-", "oscillate": {"amplitude": 0.02, "period": 0.3, "rest": 0.03}},
    "output": {"attributes": ["velocity", "density", "id"]},
}


def interpreter() -> str:
    """The venv's real interpreter (qemu runs a binary, not the venv's symlink)."""
    return os.path.realpath(sys.executable)


def run_frames(scene: Path, out: Path, cpu: str | None, frames: str) -> list[str]:
    """sha256 lines of `pbf run` (1 thread), natively (cpu None) or under qemu -cpu CPU, with
    an empty offline cache of its own."""
    cache = Path(tempfile.mkdtemp(prefix="pbf-ti-cache-"))
    env = dict(os.environ, TI_OFFLINE_CACHE_FILE_PATH=str(cache),
               PYTHONPATH=os.pathsep.join([str(ROOT)] + [p for p in sys.path if p]))
    cmd = [interpreter(), "-m", "pbf_cli", "run", str(scene), "--out", str(out), "--frames",
           frames, "--threads", "1", "-q", "--overwrite"]
    if cpu:
        cmd = [QEMU, "-cpu", cpu] + cmd
    try:
        r = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=ROOT, timeout=900)
    finally:
        shutil.rmtree(cache, ignore_errors=True)
    assert r.returncode == 0, f"{cpu or 'native'}: {r.stderr[-2000:]}"
    c = subprocess.run([interpreter(), "-m", "pbf_cli", "checksum", str(out), "--relative"],
                       env=env, capture_output=True, text=True, check=True)
    return c.stdout.splitlines()


SCENES = {"levers_3d": (LEVERS_3D, "2"), "obstacles_3d": (OBSTACLES_3D, "1")}
# The suite runs the levers under Nehalem (no AVX, no FMA: the CPU furthest from the host's);
# PBF_PORTABLE_ALL=1 runs every scene under every CPU, obstacles_3d under Haswell included
# (~5 minutes of one worker on a quiet 2-core machine, which kept the suite past 15 minutes
# with an empty kernel cache: 15 min 43 s, 2026-12-22). benchmarks/portable_scenes.py checks
# every bundled scene under both CPUs.
PAIRS = ([(s, c) for s in SCENES for c in CPUS] if os.environ.get("PBF_PORTABLE_ALL")
         else [("levers_3d", "Nehalem")])


@functools.lru_cache(maxsize=None)
def native_sums(name: str, folder: str) -> tuple[str, ...]:
    """The native run's checksums, once per scene and worker."""
    scene, frames = SCENES[name]
    path = Path(folder) / f"{name}.toml"
    path.write_text(to_toml(scene))
    return tuple(run_frames(path, Path(folder) / f"{name}-native", None, frames))


@pytest.mark.skipif(QEMU is None, reason="qemu-x86_64 not installed (apt-get install qemu-user)")
@pytest.mark.parametrize("name, cpu", PAIRS)
def test_frames_identical_on_another_cpu(name, cpu, tmp_path, tmp_path_factory):
    native = native_sums(name, str(tmp_path_factory.getbasetemp()))
    assert native[0].endswith("frame_0000.ply") and len(native) == int(SCENES[name][1]) + 1
    scene, frames = SCENES[name]
    path = tmp_path / f"{name}.toml"
    path.write_text(to_toml(scene))
    assert tuple(run_frames(path, tmp_path / cpu, cpu, frames)) == native, \
        f"{name}: -cpu {cpu} differs from native"
