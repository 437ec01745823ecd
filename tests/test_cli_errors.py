"""Bad input gets one clear line (file, key path, what was expected), exit code 2, no traceback,
and nothing written to --out. Every case goes through the real CLI with click's CliRunner."""

import copy
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from pbf_cli.commands import main

from tiny_scenes import del_key, set_key, to_toml

ROOT = Path(__file__).resolve().parent.parent

# The example scene, every optional table present, so a mutation can reach any key.
BASE = {
    "scene": {"name": "base", "dimension": 3, "frames": 2, "fps": 30, "seed": 0},
    "domain": {"min": [0.0, 0.0, 0.0], "max": [1.6, 0.8, 0.6]},
    "fluid": {"particles": 2500, "rest_density": 1000.0,
              "block": [{"min": [0.0, 0.0, 0.0], "max": [0.4, 0.8, 0.6],
                         "velocity": [0.0, 0.0, 0.0]}]},
    "solver": {"substeps": 4, "iterations": 4, "gravity": [0.0, -9.81, 0.0],
               "tensile": {"k": 0.1, "n": 4, "dq": 0.2}, "viscosity": {"c": 0.01},
               "vorticity": {"epsilon": 0.0002}},
    "pusher": {"wall": "x+", "keyframes": [[0.0, 1.6], [1.0, 1.1], [2.0, 1.6]], "repeat": True},
    "output": {"attributes": ["velocity", "density"]},
}
BASE_2D = {
    "scene": {"dimension": 2, "frames": 2},
    "domain": {"min": [0.0, 0.0], "max": [2.0, 1.0]},
    "fluid": {"particles": 500, "block": [{"min": [0.0, 0.0], "max": [0.8, 0.5]}]},
    "pusher": {"wall": "x-", "keyframes": [[0.0, 0.0], [1.5, 0.8]]},
}

NAN, INF = float("nan"), float("inf")


def s(path, value):
    return lambda d: set_key(d, path, value)


def rm(path):
    return lambda d: del_key(d, path)


def both(*fs):
    def apply(d):
        for f in fs:
            f(d)
    return apply


def in_2d(f):
    return ("2d", f)


# (id, mutation of BASE (or raw text, or ("2d", mutation of BASE_2D)), key path, fragment)
CASES = [
    ("toml-syntax", "[scene\ndimension = 3\n", "", "TOML syntax error"),
    ("toml-duplicate-key", to_toml(BASE) + "\n[scene]\nseed = 1\n", "", "TOML syntax error"),
    ("unknown-table", s("solvr", {"substeps": 4}), "solvr", "unknown key"),
    ("unknown-key-scene", s("scene.frame", 3), "scene.frame", "unknown key"),
    ("unknown-key-solver", s("solver.substep", 4), "solver.substep", "unknown key"),
    ("unknown-key-block", s("fluid.block[0].velocty", [0, 0, 0]), "fluid.block[0].velocty",
     "unknown key"),
    ("unknown-key-subtable", s("solver.tensile.kk", 1.0), "solver.tensile.kk", "unknown key"),
    ("unknown-key-pusher", s("pusher.repeats", True), "pusher.repeats", "unknown key"),
    ("type-int-as-string", s("solver.substeps", "4"), "solver.substeps", "integer"),
    ("type-int-as-float", s("scene.dimension", 3.0), "scene.dimension", "integer"),
    ("type-int-as-bool", s("solver.iterations", True), "solver.iterations", "integer"),
    ("type-number-as-bool", s("fluid.rest_density", True), "fluid.rest_density", "number"),
    ("type-number-as-string", s("scene.fps", "30"), "scene.fps", "number"),
    ("type-bool", s("pusher.repeat", "yes"), "pusher.repeat", "true or false"),
    ("type-string", s("pusher.wall", 1), "pusher.wall", "string"),
    ("type-vector-scalar", s("domain.min", 0.0), "domain.min", "list of 3 numbers"),
    ("type-vector-element", s("fluid.block[0].velocity", [0.0, "a", 0.0]),
     "fluid.block[0].velocity[1]", "number"),
    ("type-table", s("solver.tensile", 0.1), "solver.tensile", "table"),
    ("type-attributes", s("output.attributes", "velocity"), "output.attributes", "list"),
    ("nan-vector", s("solver.gravity", [0.0, NAN, 0.0]), "solver.gravity[1]", "finite"),
    ("inf-scalar", s("fluid.rest_density", INF), "fluid.rest_density", "finite"),
    ("nan-subtable", s("solver.tensile.k", NAN), "solver.tensile.k", "finite"),
    ("inf-domain", s("domain.max", [1.6, INF, 0.6]), "domain.max[1]", "finite"),
    ("inf-keyframe", s("pusher.keyframes", [[0.0, 1.6], [1.0, -INF]]),
     "pusher.keyframes[1][1]", "finite"),
    ("dimension-4", s("scene.dimension", 4), "scene.dimension", "2 or 3"),
    ("dimension-1", s("scene.dimension", 1), "scene.dimension", "2 or 3"),
    ("dimension-missing", rm("scene.dimension"), "scene.dimension", "missing"),
    ("vector-short", s("domain.min", [0.0, 0.0]), "domain.min", "3 numbers"),
    ("vector-long", s("solver.gravity", [0.0, -9.81, 0.0, 0.0]), "solver.gravity", "3 numbers"),
    ("vector-block-velocity", s("fluid.block[0].velocity", [0.0, 0.0]),
     "fluid.block[0].velocity", "3 numbers"),
    ("vector-2d-domain", in_2d(s("domain.max", [2.0, 1.0, 1.0])), "domain.max", "2 numbers"),
    ("domain-min-eq-max", s("domain.max", [1.6, 0.0, 0.6]), "domain.max", "max > min"),
    ("domain-min-gt-max", s("domain.min", [2.0, 0.0, 0.0]), "domain.max", "max > min"),
    ("block-min-gt-max", s("fluid.block[0].min", [0.5, 0.0, 0.0]), "fluid.block[0].max",
     "max > min"),
    ("block-outside-max", s("fluid.block[0].max", [0.4, 0.9, 0.6]), "fluid.block[0].max",
     "outside the domain"),
    ("block-outside-min", s("fluid.block[0].min", [-0.1, 0.0, 0.0]), "fluid.block[0].min",
     "outside the domain"),
    ("block-missing", rm("fluid.block"), "fluid.block", "missing"),
    ("domain-missing", rm("domain"), "domain", "missing"),
    ("particles-zero", s("fluid.particles", 0), "fluid.particles", ">= 1"),
    ("particles-negative", s("fluid.particles", -5), "fluid.particles", ">= 1"),
    ("spacing-negative", both(rm("fluid.particles"), s("fluid.spacing", -0.02)),
     "fluid.spacing", "> 0"),
    ("spacing-zero", both(rm("fluid.particles"), s("fluid.spacing", 0.0)), "fluid.spacing", "> 0"),
    ("particles-and-spacing", s("fluid.spacing", 0.02), "fluid.particles", "not both"),
    ("neither-particles-nor-spacing", rm("fluid.particles"), "fluid.particles", "exactly one"),
    ("spacing-holds-nothing", both(rm("fluid.particles"), s("fluid.spacing", 0.5)),
     "fluid.spacing", "no particle"),
    ("substeps-zero", s("solver.substeps", 0), "solver.substeps", ">= 1"),
    ("substeps-negative", s("solver.substeps", -2), "solver.substeps", ">= 1"),
    ("iterations-zero", s("solver.iterations", 0), "solver.iterations", ">= 1"),
    ("rest-density-zero", s("fluid.rest_density", 0.0), "fluid.rest_density", "> 0"),
    ("fps-zero", s("scene.fps", 0), "scene.fps", "> 0"),
    ("frames-negative", s("scene.frames", -1), "scene.frames", ">= 0"),
    ("wall-unknown", s("pusher.wall", "w+"), "pusher.wall", "x-, x+, y-, y+, z-, z+"),
    ("wall-unsigned", s("pusher.wall", "x"), "pusher.wall", "expected one of"),
    ("wall-z-in-2d", in_2d(s("pusher.wall", "z+")), "pusher.wall", "x-, x+, y-, y+, got 'z+'"),
    ("keyframes-equal-times", s("pusher.keyframes", [[0.0, 1.6], [1.0, 1.1], [1.0, 1.6]]),
     "pusher.keyframes[2]", "increase"),
    ("keyframes-decreasing", s("pusher.keyframes", [[0.0, 1.6], [2.0, 1.1], [1.0, 1.6]]),
     "pusher.keyframes[2]", "increase"),
    ("keyframes-negative-time", s("pusher.keyframes", [[-1.0, 1.6], [1.0, 1.1]]),
     "pusher.keyframes[0]", ">= 0"),
    ("keyframe-not-a-pair", s("pusher.keyframes", [[0.0, 1.6], [1.0]]), "pusher.keyframes[1]",
     "pair"),
    ("keyframes-and-oscillate", s("pusher.oscillate", {"amplitude": 0.1, "period": 1.0}),
     "pusher.keyframes", "not both"),
    ("pusher-leaves-domain", s("pusher.keyframes", [[0.0, 1.6], [1.0, 1.7]]),
     "pusher.keyframes", "leave the domain"),
    ("pusher-leaves-domain-2d", in_2d(s("pusher.keyframes", [[0.0, -0.1], [1.0, 0.5]])),
     "pusher.keyframes", "leave the domain"),
    ("pusher-crosses-opposite-wall", s("pusher.keyframes", [[0.0, 1.6], [1.0, 0.05]]),
     "pusher.keyframes", "opposite wall"),
    ("pusher-beyond-opposite-wall-2d", in_2d(s("pusher.keyframes", [[0.0, 0.0], [1.0, 2.0]])),
     "pusher.keyframes", "opposite wall"),
    ("oscillate-leaves-domain",
     both(rm("pusher.keyframes"), s("pusher.oscillate", {"amplitude": 0.2, "period": 1.0,
                                                         "rest": 1.5})),
     "pusher.oscillate", "leave the domain"),
    ("attribute-unknown", s("output.attributes", ["velocity", "pressure"]), "output.attributes",
     "'pressure'"),
    ("attribute-twice", s("output.attributes", ["id", "id"]), "output.attributes", "twice"),
    ("memory-tiny-spacing", both(rm("fluid.particles"), s("fluid.spacing", 1e-4)),
     "fluid.spacing", "memory"),
    ("memory-huge-count", s("fluid.particles", 10**9), "fluid.particles", "GiB"),
]


def _write(tmp_path, case) -> Path:
    p = tmp_path / "bad scene.toml"  # a space: the file name must survive quoting
    if isinstance(case, str):
        p.write_text(case)
        return p
    if isinstance(case, tuple):
        base, mutate = copy.deepcopy(BASE_2D), case[1]
    else:
        base, mutate = copy.deepcopy(BASE), case
    mutate(base)
    p.write_text(to_toml(base))
    return p


def _assert_one_line_error(result, path, key, fragment):
    assert result.exit_code == 2, result.output
    assert isinstance(result.exception, SystemExit)
    assert result.stdout == ""  # errors go to stderr; stdout stays clean for pipes
    text = result.stderr.strip()
    assert "Traceback" not in result.output
    assert len(text.splitlines()) == 1, text
    assert str(path) in text
    if key:
        assert f"{path}: {key}: " in text
    assert fragment in text


def test_the_base_scenes_are_valid(tmp_path):
    runner = CliRunner()
    for base in (BASE, BASE_2D):
        p = tmp_path / "ok.toml"
        p.write_text(to_toml(base))
        result = runner.invoke(main, ["validate", str(p)])
        assert result.exit_code == 0, result.output


@pytest.mark.parametrize("case, key, fragment", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_scene_is_refused_by_validate_and_run(tmp_path, case, key, fragment):
    path = _write(tmp_path, case)
    runner = CliRunner()
    result = runner.invoke(main, ["validate", str(path)])
    _assert_one_line_error(result, path, key, fragment)

    absent, empty = tmp_path / "out", tmp_path / "empty"
    empty.mkdir()
    for out in (absent, empty):
        result = runner.invoke(main, ["run", str(path), "--out", str(out), "--quiet"])
        _assert_one_line_error(result, path, key, fragment)
    assert not absent.exists()
    assert list(empty.iterdir()) == []


# --------------------------------------------------------------------------- files and --out


def _good_scene(tmp_path) -> Path:
    p = tmp_path / "good.toml"
    p.write_text(to_toml(BASE))
    return p


def _refused(args, path, key, fragment):
    result = CliRunner().invoke(main, args)
    _assert_one_line_error(result, path, key, fragment)


def test_missing_file(tmp_path):
    path = tmp_path / "no_such.toml"
    _refused(["validate", str(path)], path, "", "no such file")
    _refused(["run", str(path), "--out", str(tmp_path / "out")], path, "", "no such file")
    assert not (tmp_path / "out").exists()


def test_directory_given_as_scene(tmp_path):
    path = tmp_path / "a_folder.toml"
    path.mkdir()
    for args in (["validate", str(path)], ["run", str(path), "--out", str(tmp_path / "out")]):
        result = CliRunner().invoke(main, args)
        assert result.exit_code == 2 and "Traceback" not in result.output
        text = result.stderr.strip()
        assert len(text.splitlines()) == 1 and str(path) in text and "directory" in text
    assert not (tmp_path / "out").exists()


def test_binary_file_given_as_scene(tmp_path):
    path = tmp_path / "frame.toml"
    path.write_bytes(b"ply\n\xff\xfe\x00\x01binary")
    _refused(["validate", str(path)], path, "", "not a text file")


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0,
                    reason="root reads a file whatever its mode (the directory case covers "
                           "an unreadable scene)")
def test_unreadable_file(tmp_path):
    path = _good_scene(tmp_path)
    path.chmod(0)
    try:
        _refused(["validate", str(path)], path, "", "permission denied")
        _refused(["run", str(path), "--out", str(tmp_path / "out")], path, "", "permission denied")
    finally:
        path.chmod(0o644)
    assert not (tmp_path / "out").exists()


def test_out_that_is_a_file(tmp_path):
    scene = _good_scene(tmp_path)
    out = tmp_path / "out.ply"
    out.write_bytes(b"not a folder")
    result = CliRunner().invoke(main, ["run", str(scene), "--out", str(out)])
    assert result.exit_code == 2 and "Traceback" not in result.output
    text = result.stderr.strip()
    assert len(text.splitlines()) == 1 and "--out" in text and str(out) in text
    assert "is a file" in text
    assert out.read_bytes() == b"not a folder"


@pytest.mark.parametrize("held", ["frame_0000.ply", "manifest.json"])
def test_out_holding_frames_needs_overwrite(tmp_path, held):
    scene = _good_scene(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    (out / held).write_bytes(b"an earlier run")
    (out / "notes.txt").write_text("not ours")
    result = CliRunner().invoke(main, ["run", str(scene), "--out", str(out)])
    assert result.exit_code == 2 and "Traceback" not in result.output
    text = result.stderr.strip()
    assert len(text.splitlines()) == 1 and str(out) in text and "--overwrite" in text
    assert sorted(p.name for p in out.iterdir()) == sorted([held, "notes.txt"])
    assert (out / held).read_bytes() == b"an earlier run"


def _has_gpu() -> bool:
    return (sys.platform == "darwin" or Path("/dev/nvidia0").exists()
            or Path("/dev/dri").exists() or Path("/dev/kfd").exists())


@pytest.mark.skipif(_has_gpu(), reason="this machine has a GPU device node")
def test_arch_gpu_without_a_gpu_is_one_line_exit_2(tmp_path):
    """In a subprocess: Taichi's GPU probing runs in C++ and writes to the real file descriptors
    (and the OpenGL probe has crashed the whole process on a headless machine)."""
    scene = ROOT / "configs" / "paper_2d.toml"
    out = tmp_path / "out"
    pbf = shutil.which("pbf", path=str(Path(sys.executable).parent)) or "pbf"
    env = {k: v for k, v in os.environ.items() if not k.startswith("TI_")}
    proc = subprocess.run([pbf, "run", str(scene), "--out", str(out), "--arch", "gpu",
                           "--frames", "1"], capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    assert proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "--arch gpu" in lines[0] and "GPU" in lines[0]
    assert not out.exists()
