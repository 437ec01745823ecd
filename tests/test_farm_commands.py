"""`pbf sweep`, `pbf submit --dry-run` / missing sbatch (issue 11) and `pbf status`; no Slurm
needed."""

from __future__ import annotations

import itertools
import json
import tomllib

from pbf_cli.farm.submit import split_frames
from pbf_cli.scene.parse import load_scene

from batch_helpers import pbf, write_scene
from tiny_scenes import TINY_2D


def test_sweep_writes_the_cartesian_product_as_valid_scenes(tmp_path):
    base = write_scene(tmp_path / "base.toml", TINY_2D)
    out = tmp_path / "scenes"
    r = pbf("sweep", base, "--set", "solver.iterations=2,4,8", "--set",
            "fluid.spacing=0.02,0.04", "--out-dir", out)
    assert r.exit_code == 0, r.output
    paths = r.stdout.split()
    assert len(paths) == 6
    for (it, sp), path in zip(itertools.product((2, 4, 8), (0.02, 0.04)), paths):
        assert path.endswith(f"base__iterations-{it}__spacing-{sp}.toml")
        assert pbf("validate", path).exit_code == 0
        sc = load_scene(path)
        assert sc.solver.iterations == it and sc.fluid.spacing == sp
        assert sc.scene.name == f"base__iterations-{it}__spacing-{sp}"
        raw = tomllib.loads(open(path).read())
        assert raw["pusher"] == TINY_2D["pusher"]  # everything else as in the base


def test_sweep_refuses_unknown_keys_and_wrong_types_and_writes_nothing(tmp_path):
    base = write_scene(tmp_path / "base.toml", TINY_2D)
    out = tmp_path / "scenes"
    for spec, fragment in [("solver.iteratons=2", "solver.iteratons: unknown key"),
                           ("solver.iterations=4,two", "solver.iterations: expected an integer"),
                           ("fluid.spacing=0.02,[1]", "fluid.spacing: expected a number"),
                           ("scene.dimension=4", "scene.dimension: expected 2 or 3"),
                           ("iterations=2", "expected TABLE.KEY=VALUE"),
                           ("solver.iterations=", "one or more comma-separated values")]:
        r = pbf("sweep", base, "--set", spec, "--out-dir", out)
        lines = r.stderr.strip().splitlines()
        assert r.exit_code == 2 and len(lines) == 1 and fragment in lines[0], (spec, r.stderr)
        assert not out.exists()


def test_chunks_cover_every_frame_once():
    for frames, chunk in itertools.product((0, 1, 7, 12, 100), (1, 3, 4, 50)):
        parts = split_frames(frames, chunk)
        covered = [f for a, b in parts for f in range(a, b + 1)]
        assert covered == list(range(frames + 1)), (frames, chunk)
        assert all((b if a == 0 else b - a + 1) <= chunk for a, b in parts)  # frames simulated


def test_dry_run_prints_chained_requeueable_scripts(tmp_path):
    scene = write_scene(tmp_path / "shot.toml", TINY_2D, **{"scene.frames": 12})
    r = pbf("submit", scene, "--out-root", tmp_path / "farm", "--chunk", "5", "--cpus", "2",
            "--mem", "2G", "--time", "00:10:00", "--partition", "render", "--dry-run")
    assert r.exit_code == 0, r.output
    scripts = r.stdout.split("# EOF\n")[:-1]
    assert len(scripts) == 3
    for k, (text, frames) in enumerate(zip(scripts, ("0:5", "6:10", "11:12"))):
        for line in ("#SBATCH --requeue", "#SBATCH --cpus-per-task=2", "#SBATCH --mem=2G",
                     "#SBATCH --time=00:10:00", "#SBATCH --partition=render",
                     f"--frames {frames} --resume --log-format json --threads 2"):
            assert line in text, (k, line)
        assert ("--dependency=afterok" in text) == (k > 0)
        assert "\nexec " in text  # pbf itself receives Slurm's SIGTERM
    assert not (tmp_path / "farm").exists()


def test_submit_without_sbatch_is_one_line_exit_2(tmp_path, monkeypatch):
    scene = write_scene(tmp_path / "shot.toml", TINY_2D)
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    r = pbf("submit", scene, "--out-root", tmp_path / "farm")
    lines = r.stderr.strip().splitlines()
    assert r.exit_code == 2 and len(lines) == 1 and "sbatch: not found" in lines[0], r.stderr
    assert not (tmp_path / "farm").exists()


def test_submit_refuses_a_bad_scene(tmp_path):
    scene = write_scene(tmp_path / "bad.toml", TINY_2D, **{"solver.iterations": 0})
    r = pbf("submit", scene, "--out-root", tmp_path / "farm", "--dry-run")
    assert r.exit_code == 2 and "solver.iterations" in r.stderr


def test_status_of_a_plain_run_folder_and_bad_folders(tmp_path):
    r = pbf("status", tmp_path / "nope")
    assert r.exit_code == 2 and "no such output folder" in r.stderr
    (tmp_path / "empty").mkdir()
    r = pbf("status", tmp_path / "empty")
    assert r.exit_code == 3 and "not started, frames 0/?" in r.stdout  # 3: frames missing


def test_status_exit_code_says_done_failed_or_incomplete(tmp_path):
    """0 all done, 1 a failure (here a frame that no longer matches its checksum), 3 frames
    missing with no failure (a folder not started): what a farm script branches on."""
    scene = write_scene(tmp_path / "s.toml", TINY_2D, **{"scene.frames": 2})
    assert pbf("run", scene, "--out", tmp_path / "done", "--quiet").exit_code == 0
    r = pbf("status", tmp_path / "done")
    assert r.exit_code == 0 and "done, frames 3/3" in r.stdout
    (tmp_path / "empty").mkdir()
    assert pbf("status", tmp_path / "done", tmp_path / "empty").exit_code == 3
    frame = tmp_path / "done" / "frame_0001.ply"
    data = frame.read_bytes()
    frame.write_bytes(data[:-1] + bytes([data[-1] ^ 0xFF]))
    r = pbf("status", tmp_path / "done", tmp_path / "empty", "--json")
    assert r.exit_code == 1 and json.loads(r.stdout)[0]["verifies"] is False
