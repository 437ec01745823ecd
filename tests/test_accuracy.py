"""Issue 4: error metrics and convergence control, the Martin & Moyce validation, `pbf bench`."""

import csv
import json
import math
import re
import sys
import textwrap

import numpy as np
import pytest
from click.testing import CliRunner

from pbf_cli.commands import main
from pbf_cli.measure import tank
from pbf_cli.measure import validation as v
from pbf_cli.measure.bench import pareto, plot_pareto, select_configs, sweep_configs
from pbf_cli.scene.parse import parse_scene

COLUMN_2D = """
    [scene]
    dimension = 2
    frames = 4
    fps = 30
    [domain]
    min = [0.0, 0.0]
    max = [0.4, 0.4]
    [fluid]
    spacing = 0.02
    [[fluid.block]]
    min = [0.0, 0.0]
    max = [0.2, 0.3]
    [solver]
    substeps = 4
    {solver}
"""

METRIC_KEYS = ("mean_compression", "max_compression", "solver_error", "iterations", "substeps",
               "max_speed", "cfl", "kinetic_energy", "mean_density_ratio", "max_density_ratio")


def run_frames(text):
    from pbf_cli.sim.runner import Simulation

    sim = Simulation(parse_scene(textwrap.dedent(text)))
    stats = []
    sim.run(sim.scene.scene.frames, lambda i, st, s: stats.append(s))
    return sim, stats[1:]


# --------------------------------------------------------------------------- convergence control


def test_error_target_is_reached_and_iterations_reported(taichi_cpu):
    from pbf_cli.sim.runner import Simulation

    sim = Simulation(parse_scene(textwrap.dedent(COLUMN_2D.format(
        solver="max_density_error = 0.0005\n    min_iterations = 2\n    max_iterations = 200\n"
               "    cfl = 0.4\n    max_substeps = 32"))))
    # Record every substep's dt and the max speed at its start (a read changes no state).
    substeps, step = [], sim.solver.step

    def recording_step(dt, *args):
        substeps.append((sim.frame, dt, sim.solver.max_speed()))
        return step(dt, *args)

    sim.solver.step = recording_step
    stats = []
    sim.run(sim.scene.scene.frames, lambda i, st, s: stats.append(s))
    stats = stats[1:]
    for s in stats:
        assert 2 <= s["iterations"] < 200  # the count used is reported, here a mean per substep
        assert 0.0 <= s["solver_error"] <= 0.0005 + 1e-9  # the last substep met the target
        assert s["mean_compression"] < 0.002  # measured after the frame, from the positions
        assert 4 <= s["substeps"] <= 32
    assert max(s["substeps"] for s in stats) > 4
    # CFL stepping substep by substep: each dt keeps (max speed at its start) x dt / spacing
    # within cfl, and a frame's substeps add up to exactly its time.
    d, frame_dt = sim.layout.spacing, sim.frame_dt
    for frame, dt, speed in substeps:
        assert speed * dt / d <= 0.4 * (1 + 1e-6)
    for frame in range(len(stats)):
        dts = [dt for f, dt, _ in substeps if f == frame]
        assert len(dts) == stats[frame]["substeps"]
        assert sum(dts) == pytest.approx(frame_dt, rel=1e-12)


def test_a_met_target_counts_only_the_corrections_applied(taichi_cpu):
    """A target met at once stops after min_iterations corrections and reports exactly that:
    the lambda pass that only measured the error is not an iteration."""
    # Two iterations compress this column by ~7 %: the guard would stop both runs (off here).
    # Plain Jacobi at relaxation 1, no peak bound and no coarse step, as fixed mode: the same
    # two corrections.
    _, loose = run_frames(COLUMN_2D.format(solver="max_density_error = 0.5\n"
                                                   "    min_iterations = 2\n    guard = false\n"
                                                   "    relaxation = 1.0\n    chebyshev_rho = 0.0\n"
                                                   "    max_peak_error = 1.0\n    cfl = 0.4\n"
                                                   "    reuse_denominators = false\n"
                                                   "    coarse_correction = false"))
    _, fixed = run_frames(COLUMN_2D.format(solver="iterations = 2\n    cfl = 0.4\n"
                                                   "    guard = false"))
    assert [s["iterations"] for s in loose] == [2.0] * len(loose)
    assert [s["mean_compression"] for s in loose] == [s["mean_compression"] for s in fixed]


def test_fixed_iterations_report_their_count_and_last_error(taichi_cpu):
    _, stats = run_frames(COLUMN_2D.format(solver="iterations = 3\n    guard = false"))
    for s in stats:
        assert s["iterations"] == 3
        assert s["substeps"] == 4
        assert s["solver_error"] >= 0.0  # reported in fixed-count mode too, not -1
    assert any(s["solver_error"] > 0.0 for s in stats)


def test_metrics_in_manifest_json_log_and_progress_line(tmp_path, write_scene):
    scene = write_scene(COLUMN_2D.format(solver="max_density_error = 0.001\n    cfl = 0.4"))
    out = tmp_path / "out"
    result = CliRunner().invoke(main, ["run", str(scene), "--out", str(out), "--frames", "2",
                                       "--log-format", "json"])
    assert result.exit_code == 0, result.output
    frames = json.loads((out / "manifest.json").read_text())["frames"]
    for f in frames[1:]:
        for key in METRIC_KEYS:
            assert key in f, key
        assert f["substeps"] >= 4 and f["iterations"] >= 1
    logged = [json.loads(line) for line in result.stderr.splitlines() if line.startswith("{")]
    frame_events = [e for e in logged if e.get("event") == "frame"]
    assert frame_events and all("cfl" in e and "solver_error" in e for e in frame_events)

    result = CliRunner().invoke(main, ["run", str(scene), "--out", str(out), "--frames", "1",
                                       "--overwrite"])
    assert result.exit_code == 0, result.output
    line = next(ln for ln in result.stderr.splitlines() if ln.startswith("frame 1/"))
    for word in ("substeps", "cfl", "iterations", "error"):
        assert word in line


# --------------------------------------------------------------------------- validation


def test_experiment_data_and_error_measure():
    T, Z = np.array(v.EXPERIMENT_T), np.array(v.EXPERIMENT_Z)
    assert len(T) == len(Z) == 15 and np.all(np.diff(T) > 0)
    dense = np.linspace(0.0, 9.5, 400)
    assert np.allclose(v.front_errors(dense, np.interp(dense, T, Z)), 0.0, atol=2e-3)
    ritter = v.front_errors(dense, v.ritter_front(dense))
    assert np.all(ritter > 0.3)  # the inviscid bound runs well ahead of experiment
    # The offset compares the simulation at T - 0.175 with the experiment at T.
    late = np.interp(dense + v.RELEASE_OFFSET_T, T, Z)
    assert np.mean(np.abs(v.front_errors(dense, late, v.RELEASE_OFFSET_T))) < 3e-3
    with pytest.raises(ValueError):
        v.front_errors(dense[:100], Z[:1].repeat(100))


def test_front_ignores_detached_droplets():
    d = 0.01
    x = np.concatenate([np.arange(10) * d, [0.5]])  # a droplet far ahead of the front
    pos = np.stack([x, np.zeros_like(x)], axis=1)
    assert v.front_x(pos, d, gap=0.02) == pytest.approx(9 * d + 0.5 * d)


def test_dambreak_setup_is_dimensionless():
    small, big = v.DamBreakSetup(a=0.05), v.DamBreakSetup(a=0.5)
    assert small.substeps_per_frame() == big.substeps_per_frame()
    assert small.frames == big.frames
    assert small.fps / big.fps == pytest.approx(math.sqrt(10.0))
    s, b = v.dambreak_scene(small), v.dambreak_scene(big)
    assert b.fluid.spacing / s.fluid.spacing == pytest.approx(10.0)
    assert b.domain.max[0] / s.domain.max[0] == pytest.approx(10.0)
    three = v.dambreak_scene(v.DamBreakSetup(dim=3, wall_friction=0.005))
    assert three.dim == 3 and three.solver.wall_friction.c_f == 0.005


def test_validate_physics_tiny(tmp_path):
    out = tmp_path / "validation"
    result = CliRunner().invoke(main, ["validate-physics", "dambreak", "--dim", "2",
                                       "--resolution", "5", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "no time shift" in result.stdout and f"offset {v.RELEASE_OFFSET_T:g}" in result.stdout
    with open(out / "dambreak.csv") as f:
        rows = list(csv.DictReader(f))
    assert sum(r["series"] == "experiment" for r in rows) == 15
    sim = [r for r in rows if r["series"] == "simulation"]
    assert float(sim[-1]["T"]) >= v.EXPERIMENT_T[-1]
    Z = np.array([float(r["Z"]) for r in sim])
    assert Z[0] == pytest.approx(1.0, abs=0.05) and np.all(np.isfinite(Z))
    assert (out / "dambreak.png").stat().st_size > 1000
    errors = [float(m) for line in result.stdout.splitlines() if "mean relative front error" in line
              for m in re.findall(r"(\d+\.\d+) %", line)[:1]]
    assert len(errors) == 2 and all(e < 40 for e in errors)  # coarse, but a dam break


def test_plots_are_optional(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib -> ImportError
    assert plot_pareto([], tmp_path / "p.png") is None
    assert v.plot_fronts([], tmp_path / "f.png") is None


# --------------------------------------------------------------------------- bench


def test_pareto_front():
    pts = [(1.0, 10.0), (2.0, 5.0), (3.0, 6.0), (0.5, 20.0), (2.0, 4.0)]
    assert pareto(pts) == [3, 0, 4]


def test_sweep_configs_vary_one_knob_each():
    configs = sweep_configs(2, 16)
    knobs = {c.knob for c in configs}
    assert {"iterations", "error target", "substeps", "kernel radius"} <= knobs
    assert [c.label for c in select_configs(configs, "cfl=0.4,iterations")] == [
        "iterations=2", "iterations=4", "iterations=8", "cfl=0.4"]
    with pytest.raises(ValueError):
        select_configs(configs, "nonsense")


def test_bench_tiny(tmp_path, write_scene):
    scene = write_scene(COLUMN_2D.format(solver="iterations = 2"))
    out = tmp_path / "bench"
    result = CliRunner().invoke(main, ["bench", "--out", str(out), "--scene", str(scene),
                                       "--substeps", "4", "--resolution", "5",
                                       "--only", "baseline", "--headline", str(scene),
                                       "--headline-seconds", "0.1"])
    assert result.exit_code == 0, result.output
    for word in ("ms_per_substep", "particle_iterations_per_s", "mean_compression",
                 "ms_per_simulated_s", "front_error"):
        assert word in result.stdout
    with open(out / "scenes.csv") as f:
        scenes = list(csv.DictReader(f))
    assert len(scenes) == 1 and int(scenes[0]["substeps"]) >= 4
    assert float(scenes[0]["particle_iterations_per_s"]) > 0
    assert 0.0 <= float(scenes[0]["mean_solver_error"]) < 0.1  # a fraction, measured per frame
    with open(out / "bench.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 1 and 0 < float(rows[0]["front_error"]) < 1
    assert (out / "pareto.png").exists()
    with open(out / "headline.csv") as f:
        heads = list(csv.DictReader(f))
    assert [h["settings"] for h in heads] == [
        "default", "relaxation=1,chebyshev_rho=off,max_peak_error=off,min_iterations=2,cfl=0.4,"
                   "reuse_denominators=off,coarse_correction=off"]
    for head in heads:
        assert float(head["wall_s_per_simulated_s"]) > 0 and float(head["simulated_s"]) > 0.05
        assert float(head["substeps_per_frame"]) >= 4  # the headline's dt <= frame / 4
        assert 0 <= float(head["mean_compression"]) <= float(head["max_compression"])
    assert float(heads[0]["max_compression"]) <= 0.012 * (1 + 1e-4)  # the default peak bound


def test_bench_rejects_unknown_config(tmp_path):
    result = CliRunner().invoke(main, ["bench", "--out", str(tmp_path), "--only", "nonsense"])
    assert result.exit_code == 2 and "matches none" in result.output


# --------------------------------------------------------------------------- hydrostatic tank


def test_hydrostatic_tank_conserves_volume(taichi_cpu):
    r = tank.run_tank(tank.TankSetup(resolution=8, seconds=0.5))
    assert r.height_ratio == pytest.approx(1.0, abs=0.01)
    assert r.interior_compression <= 0.005
    assert r.max_speed < 0.5


def test_validate_physics_tank_tiny():
    result = CliRunner().invoke(main, ["validate-physics", "tank", "--resolution", "5"])
    assert result.exit_code == 0, result.output
    assert "settled height / initial" in result.stdout and "interior mean compression" in result.stdout
    assert "MISSED" not in result.stdout


# --------------------------------------------------------------------------- wall friction

SLIDING = """
    [scene]
    dimension = 2
    frames = 6
    fps = 30
    [domain]
    min = [0.0, 0.0]
    max = [2.0, 0.3]
    [fluid]
    spacing = 0.02
    [[fluid.block]]
    min = [0.0, 0.0]
    max = [0.2, 0.04]
    velocity = [1.0, 0.0]
    [solver]
    substeps = 8
    iterations = 4
"""


def test_wall_friction_is_optional_and_slows_a_sliding_layer(taichi_cpu):
    from pbf_cli.errors import SceneError

    free = parse_scene(textwrap.dedent(SLIDING))
    rough = parse_scene(textwrap.dedent(SLIDING) + "[solver.wall_friction]\nc_f = 0.05\n")
    assert free.solver.wall_friction is None and rough.solver.wall_friction.c_f == 0.05
    assert "wall_friction" not in free.to_dict()["solver"]  # absent: older hashes unchanged
    with pytest.raises(SceneError, match="solver.wall_friction.cf"):
        parse_scene(textwrap.dedent(SLIDING) + "[solver.wall_friction]\ncf = 0.05\n")

    from pbf_cli.sim.runner import Simulation

    speeds = []
    for scene in (free, rough):
        sim = Simulation(scene)
        sim.run(scene.scene.frames, lambda i, st, s: None)
        speeds.append(float(sim.state()["velocities"][:, 0].mean()))
    assert speeds[0] == pytest.approx(1.0, abs=0.01)  # free-slip walls keep the layer's speed
    # The touching layer obeys dv/dt = -c_f v^2 / d: v = 1 / (1 + 0.05 * 0.2 / 0.02) = 0.67.
    assert 0.5 < speeds[1] < 0.9
