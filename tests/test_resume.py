"""Resume after preemption, kill or crash; frame ranges; the output lock; JSON logs (issue 3).

One uninterrupted run of a tiny 2D scene (pusher and wall jitter on) is the reference; every
interrupted, resumed or chunked run must give exactly its bytes.
"""

from __future__ import annotations

import errno
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys

import numpy as np
import pytest

from pbf_cli.io.checkpoint import (
    CheckpointError,
    find_checkpoint,
    list_checkpoints,
    load_checkpoint,
    save_checkpoint,
)
from pbf_cli.io.lock import LOCK, LockHeld, OutputLock
from pbf_cli.io.manifest import JOURNAL, MANIFEST, Manifest
from pbf_cli.job import frame_range
from pbf_cli.scene.parse import load_scene

from batch_helpers import digests, frames, pbf, same_frames, spawn, stop, wait_for, write_scene
from tiny_scenes import TINY_2D

LAST = 40  # frames 0..40
EVERY = 4  # checkpoint_every


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("scene")
    # 8 substeps x 2 iterations: cheap frames (fewer substeps would be refused as too
    # compressed); both are kernel arguments, not compiled in
    return write_scene(d / "tiny.toml", TINY_2D, **{"scene.frames": LAST,
                                                    "output.checkpoint_every": EVERY,
                                                    "solver.substeps": 8,
                                                    "solver.iterations": 2})


@pytest.fixture(scope="module")
def reference(tmp_path_factory, scene_file):
    """(folder, CliRunner result) of one uninterrupted run, logged as JSON."""
    out = tmp_path_factory.mktemp("reference") / "out"
    r = pbf("run", scene_file, "--out", out, "--log-format", "json")
    assert r.exit_code == 0, r.output
    return out, r


def manifest(out):
    return Manifest.load(out / MANIFEST)  # with the per-frame journal of a killed job merged


def listed(out):
    return [e["frame"] for e in manifest(out)["frames"]]


def assert_same_as_reference(out, reference):
    ref, _ = reference
    assert same_frames(out, ref) == []
    assert [(e["frame"], e["sha256"]) for e in manifest(out)["frames"]] == \
           [(e["frame"], e["sha256"]) for e in manifest(ref)["frames"]]
    r = pbf("verify", out, "--against", ref)
    assert r.exit_code == 0, r.output


# --------------------------------------------------------------------------- the reference run


def test_reference_run_is_complete_and_checkpointed(reference, scene_file):
    out, _ = reference
    assert listed(out) == list(range(LAST + 1))
    m = manifest(out)
    assert m["complete"] is True and m["first_frame"] == 0 and m["last_frame"] == LAST
    assert m["scene_sha256"] == load_scene(scene_file).physics_hash()
    # the newest two are kept; the last frame always gets one
    assert [f for f, _ in list_checkpoints(out)] == [LAST, LAST - EVERY]
    assert not (out / LOCK).exists()  # released
    assert pbf("verify", out).exit_code == 0
    # the run moved: the pusher and gravity changed every frame
    fr = frames(out)
    assert fr["frame_0000.ply"] != fr["frame_0001.ply"] != fr[f"frame_{LAST:04d}.ply"]


def test_json_log_is_one_object_per_line(reference):
    _, r = reference
    lines = r.stderr.strip().splitlines()
    events = [json.loads(line) for line in lines]  # every line parses
    kinds = [e["event"] for e in events]
    assert kinds[0] == "start" and kinds[-1] == "done"
    frame_events = [e for e in events if e["event"] == "frame"]
    assert [e["frame"] for e in frame_events] == list(range(1, LAST + 1))
    for e in frame_events:
        for key in ("time", "wall_seconds", "mean_density_ratio", "max_density_ratio",
                    "eta_seconds", "substeps"):
            assert isinstance(e[key], (int, float)), key
    assert frame_events[-1]["eta_seconds"] == 0
    assert frame_events[0]["time"] == pytest.approx(1 / 60)
    assert [e["frame"] for e in events if e["event"] == "checkpoint"] == \
           list(range(EVERY, LAST + 1, EVERY))
    # stdout carries only the closing line
    assert r.stdout.startswith(f"wrote {LAST + 1} frames")


# --------------------------------------------------------------------------- kill, signals


def test_sigkill_mid_run_then_resume_gives_the_same_bytes(tmp_path, scene_file, reference):
    out = tmp_path / "out"
    proc = spawn("run", scene_file, "--out", out, "--quiet")
    wait_for(out / "frame_0006.ply", proc)
    proc.kill()
    proc.wait()
    assert proc.returncode == -signal.SIGKILL
    held = listed(out)  # frame 6 may be renamed into place but not yet listed: an orphan
    assert 5 <= held[-1] < LAST, "the job was not killed mid-run"
    # no truncated frame: every listed frame matches its checksum (temporaries may remain)
    ref_digests = digests(reference[0])
    m = {e["frame"]: e["sha256"] for e in manifest(out)["frames"]}
    assert all(digests(out)[f"frame_{f:04d}.ply"] == sha for f, sha in m.items())
    assert all(ref_digests[name] == d for name, d in digests(out).items())
    assert (out / LOCK).exists()  # left behind by the dead job: taken over below
    newest = list_checkpoints(out)[0][0]
    assert 4 <= newest <= held[-1]

    r = pbf("run", scene_file, "--out", out, "--resume")
    assert r.exit_code == 0, r.output
    assert "took over the stale lock" in r.stderr
    assert f"resuming from the checkpoint at frame {newest}, writing frames {held[-1] + 1}.." \
        in r.stderr
    assert_same_as_reference(out, reference)
    m = manifest(out)
    assert m["complete"] is True
    assert [j["status"] for j in m["jobs"]] == ["running", "done"]  # the killed one never ended
    assert m["jobs"][1]["resumed_from"] == newest
    assert not list(out.glob(".*.tmp*")) and not list((out / "checkpoint").glob(".*.tmp*"))


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_signal_exits_with_a_usable_checkpoint(tmp_path, scene_file, reference, sig, code):
    out = tmp_path / "out"
    proc = spawn("run", scene_file, "--out", out, "--quiet")
    wait_for(out / "frame_0004.ply", proc)
    rc, _, err = stop(proc, sig)
    assert rc == code, err
    assert "--resume" in err and "Traceback" not in err
    last = listed(out)[-1]
    assert 4 <= last < LAST
    newest, path = list_checkpoints(out)[0]
    assert newest == last  # written at the frame it stopped after, whatever checkpoint_every
    ckpt = load_checkpoint(path)
    assert ckpt.scene_sha256 == load_scene(scene_file).physics_hash()
    assert ckpt.frame == last and ckpt.state["tick"] == last * 8  # 8 substeps per frame
    m = manifest(out)
    assert m["complete"] is False and m["jobs"][-1]["status"] == "interrupted"
    assert pbf("verify", out).exit_code == 1  # incomplete, and verify says so
    if sig == signal.SIGTERM:
        r = pbf("run", scene_file, "--out", out, "--resume", "--quiet")
        assert r.exit_code == 0, r.output
        assert_same_as_reference(out, reference)


# --------------------------------------------------------------------------- resume cases


def copy_of(reference, tmp_path):
    out = tmp_path / "copy"
    shutil.copytree(reference[0], out)
    return out


def test_resume_refuses_a_changed_scene(tmp_path, reference):
    out = copy_of(reference, tmp_path)
    before = digests(out)
    changed = write_scene(tmp_path / "changed.toml", TINY_2D, **{
        "scene.frames": LAST, "output.checkpoint_every": EVERY, "solver.substeps": 8,
        "solver.iterations": 3})
    r = pbf("run", changed, "--out", out, "--resume")
    assert r.exit_code == 2
    assert "different scene" in r.stderr and "Traceback" not in r.output
    assert digests(out) == before and not (out / LOCK).exists()
    r = pbf("run", changed, "--out", out, "--resume", "--log-format", "json")  # farm form
    assert r.exit_code == 2
    (line,) = r.stderr.strip().splitlines()
    event = json.loads(line)
    assert event["event"] == "error" and event["exit_code"] == 2
    assert "different scene" in event["message"]


def test_hash_ignores_frames_and_checkpoint_every(tmp_path):
    """Extending a run or checkpointing more often may resume; any other key may not."""
    a = load_scene(write_scene(tmp_path / "a.toml", TINY_2D))
    b = load_scene(write_scene(tmp_path / "b.toml", TINY_2D, **{
        "scene.frames": 99, "output.checkpoint_every": 1}))
    c = load_scene(write_scene(tmp_path / "c.toml", TINY_2D, **{"output.attributes": ["id"]}))
    assert a.physics_hash() == b.physics_hash() != c.physics_hash()


def test_resume_of_a_finished_run_does_nothing(tmp_path, reference, scene_file):
    out = copy_of(reference, tmp_path)
    stamp = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    r = pbf("run", scene_file, "--out", out, "--resume")
    assert r.exit_code == 0, r.output
    assert "nothing to do" in r.stdout
    assert {p.name: p.stat().st_mtime_ns for p in out.iterdir()} == stamp
    # a shorter range inside a finished run is finished too
    assert pbf("run", scene_file, "--out", out, "--resume", "--frames", "5:9").exit_code == 0


def test_resume_without_checkpoint_starts_from_the_beginning(tmp_path, reference, scene_file):
    """No checkpoint and frames missing: simulate from frame 0, re-create only what is missing."""
    out = copy_of(reference, tmp_path)
    shutil.rmtree(out / "checkpoint")
    for f in range(17, LAST + 1):
        (out / f"frame_{f:04d}.ply").unlink()
    kept = {p.name: p.stat().st_mtime_ns for p in out.glob("frame_*.ply")}
    r = pbf("run", scene_file, "--out", out, "--resume", "--log-format", "json")
    assert r.exit_code == 0, r.output
    start = json.loads(r.stderr.splitlines()[0])
    assert start["event"] == "start" and start["resumed_from"] is None
    assert start["start_frame"] == 0 and start["write_from"] == 17
    assert {p.name: p.stat().st_mtime_ns for p in out.glob("frame_*.ply")
            if p.name in kept} == kept
    assert_same_as_reference(out, reference)


def test_resume_rewrites_a_missing_checkpoint_frame_from_the_checkpoint(tmp_path, reference,
                                                                       scene_file):
    """The checkpoint holds the density too, so the checkpoint's own frame is re-created exactly."""
    out = copy_of(reference, tmp_path)
    newest, _ = list_checkpoints(out)[1]  # LAST - EVERY
    for f in range(newest, LAST + 1):
        (out / f"frame_{f:04d}.ply").unlink()
    r = pbf("run", scene_file, "--out", out, "--resume", "--log-format", "json", "--quiet")
    assert r.exit_code == 0, r.output
    start = json.loads(r.stderr.splitlines()[0])
    assert (start["resumed_from"], start["write_from"]) == (newest, newest)
    assert_same_as_reference(out, reference)


def test_unwritable_folder_is_a_runtime_failure(tmp_path, monkeypatch, scene_file, reference):
    out = copy_of(reference, tmp_path)
    before = digests(out)
    real = os.access
    monkeypatch.setattr(os, "access", lambda p, mode, **kw: False if (
        str(p) == str(out) and mode == os.W_OK) else real(p, mode, **kw))
    r = pbf("run", scene_file, "--out", out, "--resume")
    assert r.exit_code == 1, r.stderr
    assert r.stderr.strip().splitlines() == [f"Error: --out {out}: folder is not writable"]
    assert digests(out) == before


def test_chunks_with_resume_equal_one_run(tmp_path, scene_file, reference):
    """A farm always passes --resume: the first chunk finds an empty folder (a fresh run)."""
    out = tmp_path / "chunks"
    for chunk in ("0:13", f"14:{LAST}"):
        r = pbf("run", scene_file, "--out", out, "--frames", chunk, "--resume", "--quiet")
        assert r.exit_code == 0, r.output
        if chunk == "0:13":
            assert listed(out) == list(range(14)) and manifest(out)["complete"] is True
    assert_same_as_reference(out, reference)
    assert manifest(out)["complete"] is True
    assert [j["frames"] for j in manifest(out)["jobs"]] == [[0, 13], [14, LAST]]
    assert [j["resumed_from"] for j in manifest(out)["jobs"]] == [None, 13]


def test_range_writes_only_that_range(tmp_path, scene_file, reference):
    out = tmp_path / "range"
    r = pbf("run", scene_file, "--out", out, "--frames", "17:21", "--quiet")
    assert r.exit_code == 0, r.output
    assert sorted(frames(out)) == [f"frame_{f:04d}.ply" for f in range(17, 22)]
    ref = frames(reference[0])
    assert all(ref[n] == b for n, b in frames(out).items())
    assert pbf("verify", out).exit_code == 0  # the folder is meant to hold 17..21 only
    m = manifest(out)
    assert (m["first_frame"], m["last_frame"], m["complete"]) == (17, 21, True)


def test_frames_option_parsing():
    assert frame_range("7", 120) == (0, 7)
    assert frame_range("3:9", 120) == (3, 9)
    assert frame_range("100:", 120) == (100, 120)
    assert frame_range(":4", 120) == (0, 4)
    for bad in ("", ":", "a", "5:3", "-1", "1:2:3"):
        with pytest.raises(ValueError):
            frame_range(bad, 120)


def test_bad_frames_and_conflicting_options_exit_2(tmp_path, scene_file):
    out = tmp_path / "out"
    assert pbf("run", scene_file, "--out", out, "--frames", "9:3").exit_code == 2
    assert pbf("run", scene_file, "--out", out, "--resume", "--overwrite").exit_code == 2
    assert not out.exists()


# --------------------------------------------------------------------------- disk full


def _fail_fsync(monkeypatch, pattern):
    """Make os.fsync raise ENOSPC for the temporary file whose name matches `pattern`,
    as a full disk does (delayed allocation surfaces at fsync)."""
    real = os.fsync

    def fsync(fd):
        name = os.readlink(f"/proc/self/fd/{fd}")
        if re.search(pattern, os.path.basename(name)):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(fd)

    monkeypatch.setattr(os, "fsync", fsync)


@pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="needs /proc")
@pytest.mark.parametrize("what, pattern", [("frame", r"^\.frame_0009\.ply\.tmp"),
                                           ("manifest", r"^manifest\.journal$"),
                                           ("checkpoint", r"^\.frame_000008\.npz\.tmp")])
def test_disk_full_keeps_earlier_frames_and_manifest(tmp_path, monkeypatch, scene_file,
                                                     reference, what, pattern):
    out = tmp_path / "full"
    if what == "manifest":  # let the first writes through: fail the one after frame 9
        real, calls = os.fsync, {"n": 0}

        def fsync(fd):
            name = os.path.basename(os.readlink(f"/proc/self/fd/{fd}"))
            if name == JOURNAL:
                calls["n"] += 1
                if calls["n"] == 10:  # one journal line per frame: fail frame 9's
                    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            return real(fd)

        monkeypatch.setattr(os, "fsync", fsync)
    else:
        _fail_fsync(monkeypatch, pattern)
    r = pbf("run", scene_file, "--out", out, "--quiet")
    assert r.exit_code == 1, r.output
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and "No space left on device" in err[0], r.stderr
    kept = listed(out)
    assert kept == list(range(kept[-1] + 1)) and kept[-1] >= 7
    assert pbf("verify", out).exit_code == 1  # incomplete, but every listed frame is intact
    ref = digests(reference[0])
    assert all(ref[n] == d for n, d in digests(out).items())
    assert sorted(digests(out)) == [f"frame_{f:04d}.ply" for f in kept]  # no orphan frame
    assert not list(out.glob(".*.tmp*")) and not list((out / "checkpoint").glob(".*.tmp*"))
    assert not (out / LOCK).exists()
    if what == "checkpoint":  # space freed: carry on (from the checkpoint before the failed one)
        monkeypatch.undo()
        r = pbf("run", scene_file, "--out", out, "--resume", "--log-format", "json", "--quiet")
        assert r.exit_code == 0, r.output
        assert json.loads(r.stderr.splitlines()[0])["resumed_from"] == 4
        assert_same_as_reference(out, reference)


# --------------------------------------------------------------------------- the lock


def test_lock_refuses_a_second_job(tmp_path, reference, scene_file):
    out = copy_of(reference, tmp_path)
    with OutputLock(out):  # this live process holds it
        owner = json.loads((out / LOCK).read_text())
        assert owner["pid"] == os.getpid() and owner["host"] == socket.gethostname()
        # a second job, in another process
        proc = subprocess.run([sys.executable, "-m", "pbf_cli", "run", str(scene_file), "--out",
                               str(out), "--resume"], capture_output=True, text=True,
                              timeout=120)
        assert proc.returncode == 2, proc.stderr
        assert f"in use by another pbf job (pid {os.getpid()}" in proc.stderr
        # and in this one
        with pytest.raises(LockHeld):
            OutputLock(out).acquire()
        assert json.loads((out / LOCK).read_text())["pid"] == os.getpid()
    assert not (out / LOCK).exists()


def test_lock_of_a_live_pid_without_flock_is_refused(tmp_path, reference, scene_file):
    """A lock file naming a live process is respected even where flock() is not shared."""
    out = copy_of(reference, tmp_path)
    alive = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (out / LOCK).write_text(json.dumps({"pid": alive.pid, "host": socket.gethostname()}))
        r = pbf("run", scene_file, "--out", out, "--resume")
        assert r.exit_code == 2 and f"in use by another pbf job (pid {alive.pid}" in r.stderr
        assert json.loads((out / LOCK).read_text())["pid"] == alive.pid
    finally:
        alive.kill()
        alive.wait()


def test_stale_lock_of_a_dead_process_is_taken_over(tmp_path, reference, scene_file):
    out = copy_of(reference, tmp_path)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (out / LOCK).write_text(json.dumps({"pid": dead.pid, "host": socket.gethostname()}))
    r = pbf("run", scene_file, "--out", out, "--resume")
    assert r.exit_code == 0, r.output
    assert "took over the stale lock" in r.stderr
    assert not (out / LOCK).exists()


def test_lock_from_another_host_is_refused(tmp_path, reference, scene_file):
    out = copy_of(reference, tmp_path)
    (out / LOCK).write_text(json.dumps({"pid": 1, "host": "some-other-node"}))
    r = pbf("run", scene_file, "--out", out, "--resume")
    assert r.exit_code == 2 and "some-other-node" in r.stderr and "delete the lock" in r.stderr


# --------------------------------------------------------------------------- checkpoint files


def test_checkpoint_round_trip_without_pickle(tmp_path, reference):
    out = reference[0]
    frame, path = list_checkpoints(out)[0]
    with np.load(path, allow_pickle=False) as z:
        assert z["positions"].dtype == np.float32 and z["ids"].dtype == np.int32
        assert {"tick", "frame", "time", "scene_sha256", "walls_min", "walls_max",
                "velocities", "density_ratio"} <= set(z.files)
        # internal (cell-sorted) order, not id order: the ids are a real permutation
        assert not np.array_equal(z["ids"], np.arange(len(z["ids"])))
    ckpt = load_checkpoint(path)
    copy = tmp_path / "c"
    copy.mkdir()
    save_checkpoint(copy, ckpt.state, ckpt.scene_sha256, "test")
    again = load_checkpoint(list_checkpoints(copy)[0][1])
    for k in ("positions", "velocities", "ids", "density_ratio"):
        assert np.array_equal(again.state[k], ckpt.state[k])
    assert again.state["tick"] == ckpt.state["tick"] and again.frame == frame


def test_damaged_checkpoint_is_skipped_for_an_older_one(tmp_path, reference):
    out = copy_of(reference, tmp_path)
    (newest, path), (older, _) = list_checkpoints(out)[:2]
    path.write_bytes(path.read_bytes()[:100])  # truncated
    with pytest.raises(CheckpointError):
        load_checkpoint(path)
    warnings = []
    ckpt, _ = find_checkpoint(out, manifest(out)["scene_sha256"], warn=warnings.append)
    assert ckpt.frame == older and len(warnings) == 1
    assert find_checkpoint(out, "f" * 64)[0] is None  # another scene's hash


def test_the_identity_hash_holds_the_arithmetic_and_taichis_release(monkeypatch, scene_file):
    """Frames depend on the code as well as the scene: a run made by other arithmetic (an
    earlier release) or another Taichi release must not be resumed by this one."""
    from pbf_cli.scene import schema

    scene = load_scene(scene_file)
    now = scene.physics_hash()
    monkeypatch.setattr(schema, "NUMERICS", schema.NUMERICS - 1)
    assert scene.physics_hash() != now
    monkeypatch.undo()
    monkeypatch.setattr(schema, "_taichi_release", lambda: "1.7.0")
    assert scene.physics_hash() != now
