"""Faults a render farm produces (issue 11): far-away worlds, cross-host locks, double signals,
durability, checkpoint pruning, renamed scenes, huge numbers, container memory limits, JSON logs.

Everything runs the real `pbf` command on the shared tiny scenes (tiny_scenes), so Taichi's
offline cache serves their kernels.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import stat
import time

import numpy as np
import pytest

from batch_helpers import digests, pbf, same_frames, spawn, stop, wait_for, write_scene
from pbf_cli.io.lock import LOCK, LockHeld, OutputLock
from pbf_cli.io.manifest import MANIFEST, Manifest
from pbf_cli.io.ply import read_ply
from tiny_scenes import TINY_2D

LAST, EVERY = 12, 4
CHEAP = {"scene.frames": LAST, "output.checkpoint_every": EVERY, "solver.substeps": 2,
         "solver.iterations": 2}


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    return write_scene(tmp_path_factory.mktemp("scene") / "tiny.toml", TINY_2D, **CHEAP)


@pytest.fixture(scope="module")
def reference(tmp_path_factory, scene_file):
    out = tmp_path_factory.mktemp("reference") / "out"
    r = pbf("run", scene_file, "--out", out, "--quiet")
    assert r.exit_code == 0, r.output
    return out


def copy_of(reference, tmp_path):
    out = tmp_path / "copy"
    shutil.copytree(reference, out)
    return out


def frames_listed(out):
    return [e["frame"] for e in Manifest.load(out / MANIFEST)["frames"]]


# --------------------------------------------------------------------------- a world far away


def test_scene_10_km_from_the_origin_gives_the_same_frames_shifted(tmp_path, reference):
    far = 10_000.0
    shifted = write_scene(tmp_path / "far.toml", TINY_2D, **CHEAP, **{
        "domain.min": [far, far], "domain.max": [far + 0.4, far + 0.4],
        "fluid.block": [{"min": [far, far], "max": [far + 0.4, far + 0.2]}],
        "pusher.keyframes": [[0.0, far + 0.4], [0.25, far + 0.3], [0.5, far + 0.4]]})
    out = tmp_path / "far"
    r = pbf("run", shifted, "--out", out, "--quiet")
    assert r.exit_code == 0, r.output
    ulp = float(np.spacing(np.float32(far + 0.4)))  # one float32 step of the output, ~1 mm
    for f in (1, LAST // 2, LAST):
        a = read_ply(reference / f"frame_{f:04d}.ply")
        b = read_ply(out / f"frame_{f:04d}.ply")
        for k in ("x", "y"):
            d = np.abs(b[k].astype(np.float64) - far - a[k].astype(np.float64)).max()
            assert d <= ulp, (f, k, d)
        assert np.array_equal(a["vx"], b["vx"]) and np.array_equal(a["vy"], b["vy"])
    # resumable from its checkpoints like any run
    (out / f"frame_{LAST:04d}.ply").unlink()
    (out / f"frame_{LAST - 1:04d}.ply").unlink()
    before = digests(out)
    r = pbf("run", shifted, "--out", out, "--resume", "--quiet")
    assert r.exit_code == 0, r.output
    after = digests(out)
    assert {k: after[k] for k in before} == before and len(after) == LAST + 1


# --------------------------------------------------------------------------- preemption onto another node


def _dead_lock_of(out, monkeypatch, host):
    """A lock taken on `host` whose node then died: its file stays, its flock and heartbeat go."""
    monkeypatch.setattr(socket, "gethostname", lambda: host)
    lock = OutputLock(out).acquire()
    lock._beating[0].set()
    lock._beating[1].join()
    os.close(lock.fd)  # what a dead node leaves behind: the file, no flock, no heartbeat
    monkeypatch.undo()
    return json.loads((out / LOCK).read_text())


def test_lock_of_another_host_is_taken_over_once_its_heartbeat_is_stale(tmp_path, monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    owner = _dead_lock_of(out, monkeypatch, "node-a")
    assert owner["host"] == "node-a"
    monkeypatch.setattr(socket, "gethostname", lambda: "node-b")
    with pytest.raises(LockHeld, match="node-a.*heartbeat is 0 s old.*taken over once it is 120 s"):
        OutputLock(out).acquire()
    old = time.time() - 121
    os.utime(out / LOCK, (old, old))
    lock = OutputLock(out).acquire()
    assert lock.took_over["host"] == "node-a"
    assert json.loads((out / LOCK).read_text())["host"] == "node-b"
    lock.release()
    assert not (out / LOCK).exists()


def test_lock_heartbeat_keeps_a_live_owner(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    lock = OutputLock(out, heartbeat=0.05).acquire()
    old = time.time() - 1000
    os.utime(out / LOCK, (old, old))
    time.sleep(0.3)
    assert time.time() - (out / LOCK).stat().st_mtime < 5  # refreshed by the owner
    lock.release()


def test_requeued_slurm_job_takes_over_its_own_lock_on_another_node(tmp_path, monkeypatch,
                                                                     scene_file, reference):
    out = copy_of(reference, tmp_path)
    monkeypatch.setenv("SLURM_JOB_ID", "4242")
    owner = _dead_lock_of(out, monkeypatch, "node-a")
    assert owner["job_id"] == "4242"
    monkeypatch.setattr(socket, "gethostname", lambda: "node-b")
    monkeypatch.setenv("SLURM_JOB_ID", "9999")  # another job: the fresh heartbeat is respected
    r = pbf("run", scene_file, "--out", out, "--resume")
    assert r.exit_code == 2 and "node-a, Slurm job 4242" in r.stderr
    monkeypatch.setenv("SLURM_JOB_ID", "4242")  # the same job, requeued onto node-b
    r = pbf("run", scene_file, "--out", out, "--resume")
    assert r.exit_code == 0, r.output
    assert "took over the stale lock" in r.stderr and "node-a" in r.stderr
    assert not (out / LOCK).exists()
