"""A run is accurate or loudly stopped (issue 8): the default error-target mode, frames redone
with more substeps, the stability guard, and refusal up front.

The resting tanks are judged from the written PLY frames with a NumPy density sum of their own
(tank_from_frames), not from the solver's numbers."""

import json
import signal
from pathlib import Path

import numpy as np
import pytest

from pbf_cli.errors import SceneError
from pbf_cli.io.ply import read_ply
from pbf_cli.scene.parse import parse_scene
from pbf_cli.solver.model import build_model, kernel_value

from batch_helpers import digests, flush_kernels, pbf, same_frames, spawn, wait_for

# Three resting tanks, each filling its box's width: 20 layers in 2D and 3D, and 60 in 2D.
TANKS = {
    "2d": ([0.5, 0.4], [0.5, 0.2]),  # 1,000 particles
    "3d": ([0.1, 0.4, 0.1], [0.1, 0.2, 0.1]),  # 2,000 particles
    "2d-60-layers": ([0.2, 0.9], [0.2, 0.6]),  # 1,200 particles
}
SPACING = 0.01
# Mean particle speed [m/s] a resting tank in the default mode stays under after 1 s.
STILL_BELOW = {"2d": 0.03, "3d": 0.05, "2d-60-layers": 0.035}


def tank_toml(name: str, solver: str = "", frames: int = 30) -> str:
    domain, block = TANKS[name]
    zero = [0.0] * len(domain)
    return (f"[scene]\nname = \"tank_{name}\"\ndimension = {len(domain)}\nframes = {frames}\n"
            f"fps = 30\n[domain]\nmin = {zero}\nmax = {domain}\n[fluid]\nspacing = {SPACING}\n"
            f"[[fluid.block]]\nmin = {zero}\nmax = {block}\n"
            + (f"[solver]\n{solver}\n" if solver else ""))


def write(tmp_path: Path, text: str, name: str = "scene.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def tank_from_frames(out: Path, dim: int, width: list[float]) -> tuple[float, float, float]:
    """(settled height, surface height, interior mean compression): the first two of the last
    frame over the first.

    The settled height is twice the centroid's (a level layer over a flat floor has its centroid
    at half its height), as `pbf validate-physics tank` measures it; the surface is the mean
    height of the top lattice layer's worth of highest particles (it also counts the top
    layer's settling into the under-dense free surface). The interior is every particle more
    than a kernel radius from the floor, the side walls and the surface, where the density is
    the plain SPH sum (no wall term) over the PLY positions."""
    files = sorted(out.glob("frame_*.ply"))
    first, last = (np.stack([read_ply(f)[c] for c in "xyz"[:dim]], axis=1).astype(np.float64)
                   for f in (files[0], files[-1]))
    per_layer = int(np.count_nonzero(first[:, 1] > first[:, 1].max() - 0.5 * SPACING))

    def surface(x):
        return np.sort(x[:, 1])[-per_layer:].mean() + 0.5 * SPACING

    model = build_model(dim, SPACING, 2.0, 1.0, "cubic")
    h = model.h
    r = np.sqrt(((last[:, None, :] - last[None, :, :]) ** 2).sum(axis=2))
    ratio = model.rest_volume * kernel_value("cubic", r, dim, h).sum(axis=1)
    lateral = [a for a in range(dim) if a != 1]
    interior = (last[:, 1] > h) & (last[:, 1] < surface(last) - h)
    for a in lateral:
        interior &= (last[:, a] > h) & (last[:, a] < width[a] - h)
    assert interior.sum() > 20
    compression = np.maximum(ratio[interior] - 1.0, 0.0).mean()
    return (last[:, 1].mean() / first[:, 1].mean(), surface(last) / surface(first),
            float(compression))


def manifest(out: Path) -> dict:
    return json.loads((out / "manifest.json").read_text())


# --------------------------------------------------------------------------- the default mode


@pytest.mark.slow
@pytest.mark.parametrize("name", list(TANKS))
def test_a_tank_with_no_solver_keys_settles_accurately(tmp_path, name):
    out = tmp_path / "out"
    r = pbf("run", write(tmp_path, tank_toml(name)), "--out", out, "--quiet")
    assert r.exit_code == 0, r.output
    dim = len(TANKS[name][0])
    height, surface, compression = tank_from_frames(out, dim, TANKS[name][0])
    assert abs(height - 1.0) <= 0.01
    assert abs(surface - 1.0) <= 0.015  # measured -1.0 to -1.1 % (the top layer settles)
    assert compression <= 0.005
    # ... and stays still. Measured at the end of its second: 0.019, 0.031 and 0.022 m/s mean
    # speed; with the coarse correction on in 2D, the 20-layer tank breathed at 0.044 m/s
    # (scene.coarse_by_default).
    last = read_ply(sorted(out.glob("frame_*.ply"))[-1])
    speed = np.sqrt(sum(last[c].astype(np.float64) ** 2 for c in ("vx", "vy", "vz")[:dim]))
    assert speed.mean() < STILL_BELOW[name], speed.mean()
    frames = manifest(out)["frames"][1:]
    assert {f["mode"] for f in frames} == {"error_target"}
    assert all(f["guard"] is not None for f in frames)
    # the substep controller found more than the 4 substeps a scene gets by default
    assert max(f["substeps"] for f in frames) > 4


def test_validate_names_the_mode(tmp_path):
    r = pbf("validate", write(tmp_path, tank_toml("2d")))
    assert r.exit_code == 0
    assert "mode:        error target 0.1 % mean compression" in r.stdout
    assert "max 1.2 % (1..50 iterations, Chebyshev rho 0.9), CFL auto," in r.stdout
    # "auto" is 1 here: a 2D scene (no coarse correction), 800 particles
    assert "per frame by CFL 1 (auto: 2 from 50,000 particles with the coarse correction" in r.stdout
    r = pbf("validate", write(tmp_path, tank_toml("2d", "substeps = 16\niterations = 4")))
    assert r.exit_code == 0
    assert "mode:        fixed, 16 substeps x 4 iterations" in r.stdout


def test_explicit_keys_choose_the_mode():
    def solver(keys):
        return parse_scene(tank_toml("2d", keys)).solver

    default = solver("")
    assert default.max_density_error == 0.001 and default.cfl == "auto"
    assert solver('cfl = "auto"').cfl == "auto" and solver("cfl = 1.5").cfl == 1.5
    with pytest.raises(SceneError, match=r"solver.cfl: expected one of auto, got 'fast'"):
        solver('cfl = "fast"')
    # The error target's convergence (issue 12): smaller epsilon, Chebyshev, a peak bound.
    assert (default.relaxation, default.chebyshev_rho, default.max_peak_error,
            default.min_iterations) == (0.25, 0.9, 0.012, 1)
    assert solver("substeps = 8").error_target  # substeps alone: still the default mode
    fixed = solver("iterations = 4")
    assert not fixed.error_target and fixed.cfl is None
    # Fixed mode keeps plain Jacobi at relaxation 1: its iterations are not checked.
    assert (fixed.relaxation, fixed.chebyshev_rho, fixed.max_peak_error) == (1.0, None, None)
    assert solver("chebyshev_rho = 0.0").chebyshev_rho is None  # 0 = plain Jacobi
    # A fixed scene resolves to what it did before the error target's defaults changed (issue
    # 12), so its identity hash, and a farm's --resume across the upgrade, survive.
    assert (fixed.relaxation, fixed.min_iterations, fixed.max_peak_error, fixed.chebyshev_rho,
            fixed.cfl, fixed.max_density_error) == (1.0, 2, None, None, None, None)
    assert solver("iterations = 4\ncfl = 0.5").cfl == 0.5
    assert solver("iterations = 4\nmax_density_error = 0.01").error_target
    # The error target's later lambda passes reuse the substep's first denominators, and a
    # coarse grid removes the bulk compression before each substep's loop (solver/coarse.py);
    # fixed mode does neither, as the paper, and its manifest and hash do not name the keys
    # (they are what they were before the keys existed).
    # The coarse step is the default in 3D only (scene.coarse_by_default: in 2D it made this
    # resting tank breathe), and a 2D scene may still ask for it.
    def solver_3d(keys):
        return parse_scene(tank_toml("3d", keys)).solver

    assert not default.coarse_correction and solver_3d("").coarse_correction
    assert solver("coarse_correction = true").coarse_correction
    assert "coarse_correction" not in parse_scene(tank_toml("2d", "")).to_dict()["solver"]
    for key, parsed, dim in (("reuse_denominators", solver, "2d"),
                             ("coarse_correction", solver_3d, "3d")):
        assert getattr(parsed(""), key) and not getattr(parsed("iterations = 4"), key)
        assert not getattr(parsed(f"{key} = false"), key)
        assert getattr(parsed(f"iterations = 4\n{key} = true"), key)
        assert key in parse_scene(tank_toml(dim, "")).to_dict()["solver"]
        assert key not in parse_scene(tank_toml(dim, "iterations = 4")).to_dict()["solver"]


# --------------------------------------------------------------------------- refused, stopped


@pytest.mark.parametrize("name", ["2d", "3d"])
def test_the_boiling_fixed_tank_is_refused_before_anything_is_written(tmp_path, name):
    out = tmp_path / "out"
    r = pbf("run", write(tmp_path, tank_toml(name, "substeps = 4\niterations = 4")), "--out", out,
            "--quiet")
    assert r.exit_code == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "solver.iterations" in lines[0]
    assert "remove solver.iterations" in lines[0] and "scene.toml" in lines[0]
    assert not out.exists()
    r = pbf("validate", tmp_path / "scene.toml")
    assert r.exit_code == 2 and "would refuse" in r.stderr


def test_the_guard_catches_the_boiling_tank_even_without_the_refusal(taichi_cpu):
    from pbf_cli.sim.runner import AccuracyError, Simulation

    sim = Simulation(parse_scene(tank_toml("2d", "substeps = 4\niterations = 4"), "tank"))
    written = []
    with pytest.raises(AccuracyError, match="stopped by the stability guard") as e:
        sim.run(30, lambda i, st, s: written.append(i))
    assert written and max(written) <= 3  # within a few frames, before the bad one
    assert f"frame {max(written) + 1}:" in str(e.value)


def test_a_fixed_run_that_compresses_is_stopped_with_one_line_even_when_quiet(tmp_path):
    # 8 x 4 passes the up-front estimate (~8 %, under the 10 % refusal) but compresses the tank
    # by ~7 % within two frames.
    out = tmp_path / "out"
    scene = write(tmp_path, tank_toml("2d", "substeps = 8\niterations = 4"))
    r = pbf("run", scene, "--out", out, "--quiet")
    assert r.exit_code == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "stopped by the stability guard" in lines[0]
    assert "mean compression" in lines[0] and "remove solver.iterations" in lines[0]
    m = manifest(out)
    stopped = int(lines[0].split("frame ")[1].split(":")[0])
    assert [f["frame"] for f in m["frames"]] == list(range(stopped))  # none past the bad one
    assert sorted(p.name for p in out.glob("frame_*.ply")) == [
        f"frame_{i:04d}.ply" for i in range(stopped)]
    assert all(digests(out)[f["file"]] == f["sha256"] for f in m["frames"])
    assert m["jobs"][-1]["status"] == "failed" and m["jobs"][-1]["error"] == lines[0][7:]
    # the explicit opt-out runs on
    r = pbf("run", write(tmp_path, tank_toml("2d", "substeps = 8\niterations = 4\nguard = false",
                                             frames=4)), "--out", tmp_path / "off", "--quiet")
    assert r.exit_code == 0, r.output


def test_run_prints_the_validate_warnings_unless_quiet(tmp_path):
    scene = write(tmp_path, tank_toml("2d", "substeps = 8\niterations = 4", frames=1))
    r = pbf("run", scene, "--out", tmp_path / "a")
    assert r.exit_code == 0
    assert r.stderr.startswith("warning: solver.substeps:")
    r = pbf("run", scene, "--out", tmp_path / "b", "--quiet")
    assert r.exit_code == 0 and r.stderr == ""


def test_a_target_missed_at_max_substeps_fails_with_one_line(tmp_path):
    out = tmp_path / "out"
    scene = write(tmp_path, tank_toml("2d", "max_substeps = 8\nmax_iterations = 5", frames=3))
    r = pbf("run", scene, "--out", out)
    assert r.exit_code == 1
    line = r.stderr.strip().splitlines()[-1]
    assert line.startswith("Error: frame 1: the error target 0.1 % was not met even at 8 "
                           "substeps")
    assert "raise solver.max_substeps (now 8)" in line
    assert [f["frame"] for f in manifest(out)["frames"]] == [0]


# --------------------------------------------------------------------------- reproducible


def test_redone_frames_are_the_same_bytes_across_threads_and_through_resume(tmp_path):
    # The tank's first frame is redone (4 -> 8 -> 16 -> 32 substeps); the controller then keeps
    # 32 (the floor is in the checkpoint). Every frame after the first takes that floor in one
    # attempt, so 8 frames leave the killed run (after frame 4) frames to redo from its
    # checkpoint as 20 did.
    scene = write(tmp_path, tank_toml("2d", frames=8).replace(
        "[fluid]", "[output]\ncheckpoint_every = 1\n[fluid]"))
    ref = tmp_path / "threads2"
    assert pbf("run", scene, "--out", ref, "--threads", "2", "--quiet").exit_code == 0
    frames = manifest(ref)["frames"]
    assert frames[1]["attempts"] > 1
    flush_kernels()  # the subprocesses load the kernels the run above compiled
    proc = spawn("run", scene, "--out", tmp_path / "threads1", "--threads", "1", "--quiet")
    assert pbf("run", scene, "--out", tmp_path / "default", "--quiet").exit_code == 0
    assert proc.wait(timeout=300) == 0
    assert same_frames(tmp_path / "threads1", ref) == []
    assert same_frames(tmp_path / "default", ref) == []
    # killed mid-run, then resumed from its newest checkpoint
    out = tmp_path / "killed"
    proc = spawn("run", scene, "--out", out, "--quiet")
    wait_for(out / "frame_0004.ply", proc)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    r = pbf("run", scene, "--out", out, "--resume", "--quiet")
    assert r.exit_code == 0, r.output
    assert same_frames(out, ref) == []


def test_the_3d_hydrostatic_tank_validates(taichi_cpu):
    from pbf_cli.measure import tank

    r = tank.run_tank(tank.TankSetup(dim=3, resolution=8, seconds=0.5))
    assert abs(r.height_ratio - 1.0) <= tank.HEIGHT_TOLERANCE
    assert r.interior_compression <= tank.INTERIOR_COMPRESSION_TARGET
    assert "3D" in tank.tank_lines(r)[0] and "error target" in tank.tank_lines(r)[0]


def test_the_substep_floor_travels_with_the_checkpoint(taichi_cpu, tmp_path):
    # A resumed run must take the same substeps as the run it continues: after the controller
    # halved a floor of 64 to 32, starting again from the scene's 4 and doubling would stop at
    # the first count that meets the target, which need not be 32.
    from pbf_cli.io.checkpoint import load_checkpoint, save_checkpoint
    from pbf_cli.sim.runner import Simulation

    scene = parse_scene(tank_toml("2d", frames=2), "tank")
    sim = Simulation(scene)
    sim.advance_frame()
    sim.substep_floor = 48
    path = save_checkpoint(tmp_path, sim.snapshot(), scene.physics_hash(), "test")
    again = Simulation(scene)
    again.restore(load_checkpoint(path).state)
    assert again.substep_floor == 48 and again.frame == 1


def test_auto_cfl_is_two_only_where_the_second_coarse_level_runs():
    """solver.cfl = "auto" (the default): the larger step where the coarse correction's second
    level runs, whose loop meets the target there for less than the substeps it saves; 1
    elsewhere, so those scenes keep their frames and identity hashes."""
    from pbf_cli.sim.guard import MAX_CFL, Bounds
    from pbf_cli.solver.model import TWO_LEVEL_FROM, resolve_cfl, second_level_runs

    n, h, tank = TWO_LEVEL_FROM, 0.05, (4.0, 3.0, 1.5)  # dam_break_3d's domain and support
    assert second_level_runs(True, n, tank, h) and resolve_cfl("auto", True) == 2.0
    assert not second_level_runs(True, n - 1, tank, h)
    assert not second_level_runs(False, 10 * n, tank, h)
    # a domain whose coarse grid would not fit runs without the correction: no second level,
    # so "auto" is 1 there too (4 cells per particle at most)
    assert not second_level_runs(True, n, (400.0, 3.0, 1.5), h)
    assert resolve_cfl("auto", False) == 1.0
    assert resolve_cfl(0.4, True) == 0.4 and resolve_cfl(None, True) is None
    # The guard's CFL bound follows the step: what grew 2.5x past the step it was sized for.
    assert Bounds.for_cfl(None).cfl == Bounds.for_cfl(0.4).cfl == Bounds.for_cfl(1.0).cfl == MAX_CFL
    assert Bounds.for_cfl(2.0).cfl == 2.0 * MAX_CFL
    # Without the coarse correction "auto" is 1 and is recorded so: a 2D default scene's
    # manifest and hash are what they were when the default was the number 1.
    two_d = parse_scene(tank_toml("2d", ""))
    assert two_d.solver.cfl == "auto" and two_d.to_dict()["solver"]["cfl"] == 1.0
    assert parse_scene(tank_toml("3d", "")).to_dict()["solver"]["cfl"] == "auto"
