"""`pbf verify` and `pbf checksum` on run folders (issue 3).

The folders are written with the real PlyExporter and Manifest from synthetic states, so these
tests need no simulation; test_resume.py runs verify on real runs too.
"""

from __future__ import annotations

import json
import shutil
import subprocess

import numpy as np
import pytest

from pbf_cli.io.manifest import MANIFEST, Manifest
from pbf_cli.io.ply import PlyExporter, frame_name
from pbf_cli.io.verify import compare_runs, max_displacement, verify_dir

from batch_helpers import pbf

N, FRAMES = 50, 5


def states(shift: float = 0.0, shift_frame: int | None = None, particle: int = 7):
    """Deterministic synthetic states; optionally one particle of one frame moved by `shift`."""
    rng = np.random.default_rng(1)
    base = rng.random((N, 3)).astype(np.float32)
    for f in range(FRAMES + 1):
        pos = (base + np.float32(0.01 * f)).astype(np.float32)
        if shift_frame == f:
            pos[particle, 0] += np.float32(shift)
        yield f, {"positions": pos, "velocities": np.full((N, 3), 0.1 * f, np.float32),
                  "density_ratio": np.ones(N, np.float32)}


def make_run(directory, **kw):
    directory.mkdir()
    exporter = PlyExporter(directory, 3, ("velocity", "density", "id"), 1000.0)
    manifest = Manifest(directory, {"scene_sha256": "0" * 64, "particles": N, "first_frame": 0,
                                    "last_frame": FRAMES})
    for f, state in states(**kw):
        name, sha = exporter.write(f, state)
        manifest.add_frame({"frame": f, "file": name, "sha256": sha})
    manifest.write()
    return directory


@pytest.fixture
def run_dir(tmp_path):
    return make_run(tmp_path / "run")


def flip_byte(path, offset=-5):
    data = bytearray(path.read_bytes())
    data[offset] ^= 0x01
    path.write_bytes(bytes(data))


def test_clean_run_verifies(run_dir):
    r = pbf("verify", run_dir)
    assert r.exit_code == 0, r.output
    assert f"all {FRAMES + 1} frames match" in r.stdout


def test_flipped_byte_fails_naming_the_frame(run_dir):
    flip_byte(run_dir / frame_name(2))
    r = pbf("verify", run_dir)
    assert r.exit_code == 1
    lines = r.stdout.strip().splitlines()
    assert lines[0].startswith("frame 2: frame_0002.ply does not match its checksum")
    assert len(lines) == 2  # one line for the bad frame, then the summary
    assert "first bad frame 2" in lines[-1]


def test_missing_frame_fails(run_dir):
    (run_dir / frame_name(3)).unlink()
    r = pbf("verify", run_dir)
    assert r.exit_code == 1
    assert "frame 3: frame_0003.ply is missing" in r.stdout


def test_extra_frame_fails(run_dir):
    shutil.copy(run_dir / frame_name(0), run_dir / frame_name(FRAMES + 1))
    r = pbf("verify", run_dir)
    assert r.exit_code == 1
    assert f"frame {FRAMES + 1}: {frame_name(FRAMES + 1)} is not listed in the manifest" in r.stdout


def test_frame_dropped_from_manifest_is_missing(run_dir):
    """A folder meant to hold 0..5 whose manifest lists only 0..3 (an interrupted run)."""
    m = json.loads((run_dir / MANIFEST).read_text())
    m["frames"] = m["frames"][:4]
    (run_dir / MANIFEST).write_text(json.dumps(m))
    for f in (4, 5):
        (run_dir / frame_name(f)).unlink()
    r = pbf("verify", run_dir)
    assert r.exit_code == 1
    assert "frames 4..5: missing from the manifest" in r.stdout


def test_bad_input_exits_2(tmp_path, run_dir):
    assert pbf("verify", tmp_path / "nowhere").exit_code == 2
    (tmp_path / "empty").mkdir()
    r = pbf("verify", tmp_path / "empty")
    assert r.exit_code == 2 and "no manifest.json" in r.stderr
    (run_dir / MANIFEST).write_text("{not json")
    r = pbf("verify", run_dir)
    assert r.exit_code == 2 and "not valid JSON" in r.stderr
    assert pbf("verify", run_dir, "--tolerance", "0.1").exit_code == 2
    assert pbf("checksum", tmp_path / "empty").exit_code == 2


def test_against_identical_run_and_manifest_file(tmp_path, run_dir):
    other = make_run(tmp_path / "other")
    assert pbf("verify", run_dir, "--against", other).exit_code == 0
    r = pbf("verify", run_dir, "--against", other / MANIFEST)
    assert r.exit_code == 0, r.output
    assert "identical" in r.stdout


def test_against_differing_run_exact_and_with_tolerance(tmp_path, run_dir):
    other = make_run(tmp_path / "other", shift=1e-3, shift_frame=3, particle=7)
    r = pbf("verify", run_dir, "--against", other)
    assert r.exit_code == 1
    assert r.stdout.splitlines()[0].startswith("frame 3: differs")
    assert "first frame that differs: 3" in r.stdout

    assert pbf("verify", run_dir, "--against", other, "--tolerance", "1e-2").exit_code == 0
    r = pbf("verify", run_dir, "--against", other, "--tolerance", "1e-4")
    assert r.exit_code == 1
    assert "frame 3: particles moved up to 0.001 m (particle 7)" in r.stdout
    report = compare_runs(run_dir, other, tolerance=1e-4)
    assert report.first_bad == 3
    assert report.max_displacement == pytest.approx(1e-3, rel=1e-3)


def test_against_frames_only_in_one_run(tmp_path, run_dir):
    other = make_run(tmp_path / "other")
    m = json.loads((other / MANIFEST).read_text())
    m["frames"] = m["frames"][:3]
    m["last_frame"] = 2
    (other / MANIFEST).write_text(json.dumps(m))
    report = compare_runs(run_dir, other)
    assert not report.ok
    assert any(line.startswith("frames 3..5: only in") for line in report.problems)


def test_displacement_matches_particles_by_id(tmp_path):
    """Rows in a different order but the same ids: no displacement."""
    a, b = tmp_path / "a.ply", tmp_path / "b.ply"
    from pbf_cli.io.ply import encode_ply

    pos = np.arange(30, dtype=np.float32).reshape(10, 3)
    ids = np.arange(10, dtype=np.int32)
    perm = np.random.default_rng(0).permutation(10)
    a.write_bytes(encode_ply(pos, {"id": ids}))
    b.write_bytes(encode_ply(pos[perm], {"id": ids[perm]}))
    assert max_displacement(a, b)[0] == 0.0


def test_checksum_is_sha256sum_format(tmp_path, run_dir):
    r = pbf("checksum", run_dir)
    assert r.exit_code == 0
    lines = r.stdout.splitlines()
    assert len(lines) == FRAMES + 1
    assert lines[0] == f"{json.loads((run_dir / MANIFEST).read_text())['frames'][0]['sha256']}  " \
                       f"{run_dir / frame_name(0)}"
    sums = tmp_path / "SHA256SUMS"
    sums.write_text(r.stdout)
    if shutil.which("sha256sum"):
        ok = subprocess.run(["sha256sum", "-c", "--quiet", str(sums)], capture_output=True)
        assert ok.returncode == 0, ok.stdout + ok.stderr
        flip_byte(run_dir / frame_name(1))
        bad = subprocess.run(["sha256sum", "-c", "--quiet", str(sums)], capture_output=True,
                             text=True)
        assert bad.returncode == 1 and "frame_0001.ply: FAILED" in bad.stdout
    rel = pbf("checksum", run_dir, "--relative").stdout.splitlines()
    assert rel[0].endswith(f"  {frame_name(0)}")


def test_verify_dir_api_report(run_dir):
    (run_dir / frame_name(1)).unlink()
    flip_byte(run_dir / frame_name(4))
    report = verify_dir(run_dir)
    assert not report.ok and report.first_bad == 1 and len(report.problems) == 2
