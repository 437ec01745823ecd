"""Helpers for the issue-3 tests (reproducible, resumable batch runs).

Runs go through the real `pbf` command: in this process with CliRunner where a signal is not
needed, or as a subprocess (`python -m pbf_cli`) where one is (SIGKILL, SIGTERM) or where a
second process is the point (determinism across processes). All use TINY_2D / TINY_3D from
tiny_scenes, so Taichi's offline cache serves their kernels to every test.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import time
from pathlib import Path

from click.testing import CliRunner

from pbf_cli.commands import main

from tiny_scenes import scene, to_toml

PBF = [sys.executable, "-m", "pbf_cli"]
ROOT = Path(__file__).resolve().parent.parent


def write_scene(path: Path, base: dict, **changes) -> Path:
    """Write base (a tiny_scenes dict) with dotted-key changes as TOML at path."""
    path.write_text(to_toml(scene(base, **changes)))
    return path


def pbf(*args) -> "CliRunner.Result":
    """Invoke the pbf command in this process; stdout and stderr kept apart."""
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def flush_kernels() -> None:
    """Write the kernels this process compiled to Taichi's offline cache now (Taichi writes it
    when a program ends: at the next ti.init or at exit), so that a `pbf` subprocess started
    next loads them instead of compiling them again (with an empty cache, seconds per scene).
    Only between runs: it ends this process's Taichi program."""
    import taichi as ti

    ti.reset()


def spawn(*args, **kw) -> subprocess.Popen:
    env = {**os.environ, "ENABLE_TAICHI_HEADER_PRINT": "0", "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen([*PBF, *map(str, args)], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


def wait_for(path: Path, proc: subprocess.Popen, timeout: float = 240.0) -> None:
    """Poll until `path` exists; fail if the process ends first."""
    t0 = time.monotonic()
    while not path.exists():
        if proc.poll() is not None:
            out, err = proc.communicate()
            raise AssertionError(f"the job ended (rc {proc.returncode}) before {path.name} "
                                 f"appeared:\n{err[-3000:]}")
        if time.monotonic() - t0 > timeout:
            proc.kill()
            raise AssertionError(f"{path.name} did not appear within {timeout} s")
        time.sleep(0.01)


def stop(proc: subprocess.Popen, sig: int, timeout: float = 120.0) -> tuple[int, str, str]:
    proc.send_signal(sig)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise
    return proc.returncode, out, err


def frames(directory: Path) -> dict[str, bytes]:
    """frame file name -> bytes, for every frame_*.ply in the folder."""
    return {p.name: p.read_bytes() for p in sorted(Path(directory).glob("frame_*.ply"))}


def digests(directory: Path) -> dict[str, str]:
    return {k: hashlib.sha256(v).hexdigest() for k, v in frames(directory).items()}


def same_frames(a: Path, b: Path) -> list[str]:
    """Names of frames that differ or exist in only one of the folders (empty = identical)."""
    fa, fb = frames(a), frames(b)
    return sorted(n for n in fa.keys() | fb.keys() if fa.get(n) != fb.get(n))


__all__ = ["PBF", "ROOT", "write_scene", "pbf", "flush_kernels", "spawn", "wait_for", "stop", "frames", "digests",
           "same_frames"]


def killed_and_resumed_run_matches(scene: Path, tmp_path: Path, frames: int) -> Path:
    """A run on one thread (returned), and a run on two threads killed (SIGKILL) after frame 5
    and resumed: asserts every one of the `frames` frames is identical; the one-thread run's
    folder is returned for further checks. Past frame 5 a scene needs a few frames only (the
    kill must land before the last; 9 do)."""
    a, b = tmp_path / "a", tmp_path / "b"
    assert pbf("run", scene, "--out", a, "-q", "--threads", "1").exit_code == 0
    # Taichi's cache holds kernels per thread count, and a killed process writes none: one
    # frame on two threads here fills it for the killed run and the resumed one
    assert pbf("run", scene, "--out", tmp_path / "warm", "-q", "--threads", "2",
               "--frames", "1").exit_code == 0
    flush_kernels()
    proc = spawn("run", scene, "--out", b, "--quiet", "--threads", "2")
    wait_for(b / "frame_0005.ply", proc)
    proc.kill()
    proc.wait()
    assert len(list(b.glob("frame_*.ply"))) < frames, "the job was not killed mid-run"
    assert pbf("run", scene, "--out", b, "-q", "--resume", "--threads", "2").exit_code == 0
    result = pbf("verify", b, "--against", a)
    assert result.exit_code == 0 and f"all {frames} frames identical" in result.stdout, \
        result.stdout
    return a


def assert_refused(scene: Path, key: str, fragment: str, out: Path) -> None:
    """`pbf validate` and `pbf run` both refuse the scene: exit 2, one line naming the file and
    the key (with `fragment` in it), no traceback, and no output folder."""
    for args in (["validate", scene], ["run", scene, "--out", out]):
        result = pbf(*args)
        assert result.exit_code == 2, result.output
        lines = result.output.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in result.output, result.output
        assert f"{scene}: {key}" in lines[0] and fragment in lines[0], lines[0]
    assert not out.exists()
