"""Installed, not only cloned: the wheel carries the bundled scenes, `pbf scenes` lists and
prints them, commands take a bundled name; the build has no license deprecation warning; and
Taichi's own C++ output (the Vulkan probe) never reaches the user."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import textwrap
from pathlib import Path

from click.testing import CliRunner

from pbf_cli.commands import main

ROOT = Path(__file__).resolve().parent.parent
BUNDLED = sorted(p.stem for p in (ROOT / "configs").glob("*.toml"))


def test_pbf_scenes_lists_and_prints_the_bundled_scenes(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # not the clone: names, not paths
    r = CliRunner().invoke(main, ["scenes"])
    assert r.exit_code == 0
    assert [line.split()[0] for line in r.stdout.splitlines()] == BUNDLED
    r = CliRunner().invoke(main, ["scenes", "paper_3d"])
    assert r.stdout == (ROOT / "configs" / "paper_3d.toml").read_text()
    r = CliRunner().invoke(main, ["validate", "paper_3d"])
    assert r.exit_code == 0 and "paper_3d" in r.stdout
    r = CliRunner().invoke(main, ["scenes", "nope"])
    assert r.exit_code == 2 and "not a bundled scene" in r.stderr


def _run(args, **kw) -> subprocess.CompletedProcess:
    p = subprocess.run([str(a) for a in args], capture_output=True, text=True, timeout=300, **kw)
    assert p.returncode == 0, (args, p.stdout[-2000:], p.stderr[-2000:])
    return p


def test_wheel_installed_into_a_fresh_venv_has_its_scenes(tmp_path):
    """Build the wheel (setuptools in pip's isolated build env, from the pip cache), install it
    without dependencies into a new venv that borrows this one's taichi, numpy, trimesh and
    click by a .pth line, and use it from a folder that has no configs/."""
    src = tmp_path / "src"  # setuptools builds in the source tree (build/): not in the clone's
    src.mkdir()
    for name in ("pyproject.toml", "setup.py", "MANIFEST.in", "README.md", "pbf_cli", "configs"):
        copy = shutil.copytree if (ROOT / name).is_dir() else shutil.copy2
        copy(ROOT / name, src / name, **({"ignore": shutil.ignore_patterns("__pycache__")}
                                         if (ROOT / name).is_dir() else {}))
    build = _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-w", tmp_path / "dist",
                  src], cwd=tmp_path)
    assert "deprecated" not in (build.stdout + build.stderr).lower()
    wheel = next((tmp_path / "dist").glob("pbf-*.whl"))
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", venv])
    py = venv / "bin" / "python"
    site = _run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]).stdout
    # After the venv's own site-packages, so the installed pbf_cli wins over the editable one
    # (a .pth path line is added to sys.path; the .pth files inside it are not run).
    Path(site.strip(), "zz_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    _run([sys.executable, "-m", "pip", "--python", py, "install", "--no-deps", "--quiet", wheel])
    work = tmp_path / "elsewhere"
    work.mkdir()
    pbf = venv / "bin" / "pbf"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    listed = _run([pbf, "scenes"], cwd=work, env=env).stdout
    assert [line.split()[0] for line in listed.splitlines()] == BUNDLED
    assert _run([pbf, "scenes", "dam_break_3d"], cwd=work, env=env).stdout \
        == (ROOT / "configs" / "dam_break_3d.toml").read_text()
    check = textwrap.dedent("""
        import pbf_cli, pbf_cli.measure.bench as b, pbf_cli.scene.bundled as s
        from pbf_cli.scene.parse import load_scene
        print(pbf_cli.__file__)
        for name in b.DEFAULT_SCENES:  # what `pbf bench` runs by default
            print(load_scene(s.resolve_scene(name)).source)
    """)
    lines = _run([py, "-c", check], cwd=work, env=env).stdout.splitlines()
    installed = Path(lines[0]).parent
    assert installed.is_relative_to(venv), lines
    for src in lines[1:]:
        assert Path(src).is_relative_to(installed / "scenes"), lines
    out = _run([pbf, "run", "paper_2d", "--out", work / "f", "--frames", "1"], cwd=work, env=env)
    assert (work / "f" / "frame_0001.ply").is_file(), out.stdout


def test_c_level_output_is_silenced_and_ours_kept(tmp_path):
    """What C/C++ writes to descriptors 1 and 2 (Taichi's "RHI Error: Can not create Vulkan
    instance" where a Vulkan loader but no GPU is installed) is dropped; Python's own output
    before and after is kept in order."""
    code = textwrap.dedent("""
        import ctypes, os, sys
        from pbf_cli.sim.backend import silenced_descriptors
        libc = ctypes.CDLL(None)
        print("before", flush=False)
        with silenced_descriptors():
            os.write(1, b"raw-out\\n"); os.write(2, b"raw-err\\n")
            libc.printf(b"printf-buffered\\n")  # stdio-buffered: flushed into /dev/null
        print("after")
        print("err-after", file=sys.stderr)
    """)
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert p.stdout == "before\nafter\n"
    assert p.stderr == "err-after\n"
