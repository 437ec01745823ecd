"""`pbf submit` / `pbf status` through a real Slurm (slurm-wlm + munge) started on this machine
by tests/slurm_cluster.py: chunked scenes complete and equal one `pbf run`, a requeued chunk
resumes, a failing chunk stops the chunks after it (issue 11).

Skipped, saying why, only where Slurm cannot be started (not installed, not root); CI installs
slurm-wlm and munge first (.ci/run). `make slurm-test` runs just these.
"""

from __future__ import annotations

import json
import time

import pytest
from test_farm_faults import blow_up_scene

from batch_helpers import pbf, same_frames, write_scene
from slurm_cluster import SlurmCluster, available
from tiny_scenes import TINY_2D

WHY = available()
# One cluster for the module: under pytest-xdist every test of it runs in the same worker.
pytestmark = [pytest.mark.skipif(WHY is not None, reason=f"no Slurm here: {WHY}"),
              pytest.mark.xdist_group("slurm")]

CHEAP = {"output.checkpoint_every": 4, "solver.substeps": 8, "solver.iterations": 2}


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    with SlurmCluster(tmp_path_factory.mktemp("slurm")) as c:
        yield c


@pytest.fixture
def slurm_env(cluster, monkeypatch):
    monkeypatch.setenv("SLURM_CONF", str(cluster.conf))
    return cluster


def submit(*args):
    r = pbf("submit", *args, "--cpus", "1", "--json")
    assert r.exit_code == 0, r.output
    return json.loads(r.stdout)["scenes"]


def job_ids(scenes):
    return [j["job_id"] for s in scenes for j in s["jobs"]]


def test_two_scenes_in_three_chunks_each_equal_one_run(tmp_path, slurm_env):
    a = write_scene(tmp_path / "a.toml", TINY_2D, **CHEAP, **{"scene.frames": 12})
    b = write_scene(tmp_path / "b.toml", TINY_2D, **{**CHEAP, "scene.frames": 12,
                                                    "solver.iterations": 3})
    scenes = submit(a, b, "--out-root", tmp_path / "farm", "--chunk", "4")
    assert [[j["frames"] for j in s["jobs"]] for s in scenes] == [[[0, 4], [5, 8], [9, 12]]] * 2
    states = slurm_env.wait_jobs_gone(job_ids(scenes))
    assert set(states.values()) == {"COMPLETED"}, states
    for scene in (a, b):
        out = tmp_path / "farm" / scene.stem
        ref = tmp_path / f"ref_{scene.stem}"
        assert pbf("run", scene, "--out", ref, "--quiet").exit_code == 0
        assert pbf("verify", out).exit_code == 0
        assert same_frames(out, ref) == [] and len(list(out.glob("frame_*.ply"))) == 13
    r = pbf("status", tmp_path / "farm" / "a", tmp_path / "farm" / "b")
    assert r.exit_code == 0
    assert r.stdout.count("done, frames 13/13, last checkpoint frame 12, manifest.json "
                          "verifies") == 2, r.stdout
    assert r.stdout.count(": done\n") == 6  # every chunk


def test_requeued_chunk_resumes_and_frames_stay_identical(tmp_path, slurm_env):
    # 30 substeps a frame: slow enough (~0.1 s a frame) to requeue chunk 2 in the middle
    slow = write_scene(tmp_path / "slow.toml", TINY_2D, **{**CHEAP, "solver.substeps": 30,
                                                          "scene.frames": 30})
    (scene,) = submit(slow, "--out-root", tmp_path / "farm", "--chunk", "10")
    out = tmp_path / "farm" / "slow"
    second = scene["jobs"][1]["job_id"]
    t0 = time.monotonic()
    while not (out / "frame_0013.ply").exists():
        assert time.monotonic() - t0 < 120, slurm_env.job(second)
        time.sleep(0.05)
    assert slurm_env.job(second)["JobState"] == "RUNNING"
    slurm_env.run("scontrol", "requeue", second)  # what preemption does: SIGTERM, back in queue
    while slurm_env.job(second)["JobState"] != "PENDING":
        time.sleep(0.1)
    # Slurm holds a requeued job back ~2 minutes; skip that, but only once the node has cleaned
    # up and a second has passed: slurmd refuses a launch credential from the same second as
    # the kill's revocation ("Job credential revoked").
    while slurm_env.run("sinfo", "-h", "-o", "%T").stdout.strip() != "idle":
        time.sleep(0.1)
    time.sleep(2)
    slurm_env.run("scontrol", "update", f"JobId={second}", "StartTime=now")
    states = slurm_env.wait_jobs_gone(job_ids([scene]))
    assert set(states.values()) == {"COMPLETED"}, states
    assert slurm_env.job(second)["Restarts"] == "1"
    events = [json.loads(line) for line in (out / "slurm" / "chunk_02.log").read_text()
              .splitlines() if line.startswith("{")]
    kinds = [e["event"] for e in events]
    assert "interrupted" in kinds, kinds  # pbf got the SIGTERM and checkpointed
    stopped = next(e for e in events if e["event"] == "interrupted")["frame"]
    restart = [e for e in events if e["event"] == "start"][-1]
    assert 13 <= stopped < 20 and restart["resumed_from"] == stopped
    ref = tmp_path / "ref"
    assert pbf("run", slow, "--out", ref, "--quiet").exit_code == 0
    assert same_frames(out, ref) == [] and pbf("verify", out).exit_code == 0


def test_failing_chunk_stops_the_chunks_after_it(tmp_path, slurm_env):
    blow = blow_up_scene(tmp_path / "blow.toml")
    (scene,) = submit(blow, "--out-root", tmp_path / "farm", "--chunk", "2")
    ids = job_ids([scene])
    assert len(ids) == 3
    states = slurm_env.wait_jobs_gone(ids)
    assert states[ids[0]] == "FAILED" and {states[i] for i in ids[1:]} == {"CANCELLED"}, states
    assert "DependencyNeverSatisfied" in slurm_env.job(ids[1])["Reason"]
    r = pbf("status", tmp_path / "farm" / "blow")
    assert r.exit_code == 1  # a chunk failed: a farm script can branch on it
    lines = r.stdout.splitlines()
    assert lines[0].startswith(f"{tmp_path / 'farm' / 'blow'}: failed, frames 1/7")
    assert f"chunk 1: frames 0..2 (Slurm job {ids[0]}): exit 1: frame 1: the simulation " \
           f"blew up" in lines[1]
    assert lines[2].endswith("chunk 2: frames 3..4 (Slurm job %s): not run" % ids[1])
    assert lines[3].endswith("not run")


def test_sbatch_refusing_a_job_is_one_line_exit_2(tmp_path, slurm_env):
    a = write_scene(tmp_path / "a.toml", TINY_2D, **{**CHEAP, "scene.frames": 12})
    r = pbf("submit", a, "--out-root", tmp_path / "farm", "--chunk", "4",
            "--partition", "no_such_partition")
    lines = r.stderr.strip().splitlines()
    assert r.exit_code == 2 and len(lines) == 1 and "sbatch refused the job" in lines[0], r.stderr
    assert "partition" in lines[0].lower()
    assert not (tmp_path / "farm").exists()  # nothing left behind
