"""Issue 12: the error target's peak bound (solver.max_peak_error) and the Chebyshev-accelerated
Jacobi loop (solver.chebyshev_rho), on a small 2D column collapse."""

import dataclasses
import textwrap

import pytest

from pbf_cli.errors import SceneError
from pbf_cli.scene.parse import parse_scene

from batch_helpers import pbf, same_frames, spawn

COLLAPSE_2D = """
    [scene]
    dimension = 2
    frames = 12
    fps = 30
    [domain]
    min = [0.0, 0.0]
    max = [0.8, 0.6]
    [fluid]
    spacing = 0.02
    [[fluid.block]]
    min = [0.0, 0.0]
    max = [0.2, 0.4]
    [solver]
    guard = false
    {solver}
"""


def collapse(**solver):
    """Per-frame (max compression, solver error, iterations x substeps) of the collapse."""
    from pbf_cli.sim.runner import Simulation

    scene = parse_scene(textwrap.dedent(COLLAPSE_2D.format(solver="")), "<collapse>")
    scene = dataclasses.replace(scene, solver=dataclasses.replace(scene.solver, **solver))
    sim = Simulation(scene)
    rows = []
    for _ in range(scene.scene.frames):
        step = sim.advance_frame()
        stats = sim.frame_stats(sim.state(), step)
        rows.append((stats["max_compression"], step.error, step.iterations * step.substeps))
    return rows


def test_the_peak_bound_holds_every_frame(taichi_cpu):
    free = collapse(max_peak_error=None)
    assert max(r[0] for r in free) > 0.005  # without the bound some particle is past 0.5 %
    bound = collapse(max_peak_error=0.005)
    assert max(r[0] for r in bound) <= 0.005 * (1 + 1e-4)
    assert all(r[1] <= 0.001 for r in bound)  # the mean target is still met
    assert sum(r[2] for r in bound) > sum(r[2] for r in free)  # and it costs iterations


def test_chebyshev_meets_the_target_in_fewer_iterations(taichi_cpu):
    plain = collapse(chebyshev_rho=None)
    fast = collapse()  # the default: relaxation 0.25, Chebyshev rho 0.9
    assert dataclasses.replace(parse_scene(textwrap.dedent(COLLAPSE_2D.format(solver="")))
                               ).solver.chebyshev_rho == 0.9
    assert all(r[1] <= 0.001 for r in fast)
    assert sum(r[2] for r in fast) < 0.95 * sum(r[2] for r in plain)


def test_chebyshev_runs_are_the_same_bytes_on_one_and_two_threads(tmp_path):
    text = textwrap.dedent(COLLAPSE_2D.format(
        solver="chebyshev_rho = 0.9\nrelaxation = 0.25\nmax_peak_error = 0.01")).replace(
        "frames = 12", "frames = 4")
    scene = tmp_path / "collapse.toml"
    scene.write_text(text)
    proc = spawn("run", scene, "--out", tmp_path / "one", "--threads", "1", "--quiet")
    assert pbf("run", scene, "--out", tmp_path / "two", "--threads", "2", "--quiet").exit_code == 0
    assert proc.wait(timeout=300) == 0
    assert same_frames(tmp_path / "one", tmp_path / "two") == []


@pytest.mark.parametrize("key,value,expected", [
    ("max_peak_error", "0.0", "max_peak_error"), ("max_peak_error", "2.0", "max_peak_error"),
    ("chebyshev_rho", "1.0", "chebyshev_rho"), ("chebyshev_rho", "-0.1", "chebyshev_rho")])
def test_the_keys_are_range_checked(key, value, expected):
    with pytest.raises(SceneError, match=expected):
        parse_scene(textwrap.dedent(COLLAPSE_2D.format(solver=f"{key} = {value}")), "<s>")
    ok = parse_scene(textwrap.dedent(COLLAPSE_2D.format(
        solver="max_peak_error = 0.012\nchebyshev_rho = 0.9")), "<s>")
    assert ok.solver.max_peak_error == 0.012 and ok.solver.chebyshev_rho == 0.9


def test_the_peak_bound_needs_an_error_target():
    text = COLLAPSE_2D.format(solver="iterations = 4\nmax_peak_error = 0.01")
    with pytest.raises(SceneError, match="max_peak_error.*max_density_error"):
        parse_scene(textwrap.dedent(text), "<s>")
    ok = parse_scene(textwrap.dedent(COLLAPSE_2D.format(solver="max_peak_error = 0.01")), "<s>")
    assert "max 1 %" in ok.solver.mode()
