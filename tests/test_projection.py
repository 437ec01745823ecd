"""The constraint projection's pieces alone (solver/projection.py): the Chebyshev schedule and
its safeguards, the local-pass decision, and the loop with each acceleration switched off."""

from __future__ import annotations

import math

import pytest

from pbf_cli.scene.parse import parse_scene
from pbf_cli.solver.projection import ChebyshevSchedule, LocalPeakPasses
from pbf_cli.solver.tuning import CHEBYSHEV_BELOW, CHEBYSHEV_PEAK_BELOW, LOCAL_MIN_GAIN

from tiny_scenes import PLAIN_2D, del_key, scene, to_toml


def test_chebyshev_weights_follow_wang_2015():
    rho = 0.9
    c = ChebyshevSchedule(rho)
    w = [c.next_omega() for _ in range(4)]
    assert w[0] == 1.0 and w[1] == pytest.approx(2.0 / (2.0 - rho**2))
    assert w[2] == pytest.approx(4.0 / (4.0 - rho**2 * w[1]))
    assert w[3] == pytest.approx(4.0 / (4.0 - rho**2 * w[2]))
    limit = 2.0 / (1.0 + math.sqrt(1.0 - rho**2))  # the optimal SOR weight it converges to
    for _ in range(200):
        last = c.next_omega()
    assert last == pytest.approx(limit, rel=1e-9)


@pytest.mark.parametrize("mean, peak, after_local, restarts", [
    (0.002, 0.01, False, False),  # falling, near rest: keep accelerating
    (0.004, 0.01, False, True),  # the mean rose since the last pass
    (CHEBYSHEV_BELOW * 1.01, 0.01, False, True),  # far from rest (mean)
    (0.002, CHEBYSHEV_PEAK_BELOW * 1.01, False, True),  # one particle far from rest
    (0.002, 0.01, True, True),  # a local pass moved only some particles
])
def test_chebyshev_safeguards_restart_the_schedule(mean, peak, after_local, restarts):
    c = ChebyshevSchedule(0.9)
    c.observe(0.003, 0.01, False)
    c.next_omega(), c.next_omega()
    c.observe(mean, peak, after_local)
    assert (c.next_omega() == 1.0) == restarts


def test_local_passes_start_once_only_the_peak_is_left_and_stop_when_they_stall():
    lp = LocalPeakPasses()
    assert not lp.decide(0.002, 0.02, max_error=0.001, max_peak=0.012)  # mean not met yet
    assert lp.decide(0.0009, 0.02, max_error=0.001, max_peak=0.012)  # only the peak is left
    assert lp.decide(0.0009, 0.015, max_error=0.001, max_peak=0.012)  # it took 25 % off
    stalled = 0.015 * (1.0 - LOCAL_MIN_GAIN / 2)
    assert not lp.decide(0.0009, stalled, max_error=0.001, max_peak=0.012)  # a full pass next
    assert not lp.decide(0.0009, 0.011, max_error=0.001, max_peak=0.012)  # the bound is met


def _falling_block():
    from pbf_cli.sim.runner import Simulation

    spec = scene(PLAIN_2D)
    for key in ("solver.substeps", "solver.iterations"):
        del_key(spec, key)  # the default mode: error target, Chebyshev on
    sim = Simulation(parse_scene(to_toml(spec), "<projection>"))
    assert sim.solver.projection.chebyshev is not None
    return sim


def _corrections_to_target(chebyshev: bool) -> int:
    sim = _falling_block()
    s, target = sim.solver, 1e-4
    if not chebyshev:
        s.projection.chebyshev = None  # the piece switched off: plain Jacobi
    for _ in range(20):  # let the floor compress the layer
        s.step(1.0 / 240, 50)
    done = s.step(1.0 / 240, 200, max_error=target, min_iterations=1)
    assert done.met and 0.0 <= done.error <= target
    return done.corrections


def test_the_loop_meets_its_target_alone_and_chebyshev_saves_corrections(taichi_cpu):
    """Switched off, the loop is plain Jacobi and still meets the target, in more corrections
    than with the acceleration (the reason it is there)."""
    plain, accelerated = _corrections_to_target(False), _corrections_to_target(True)
    assert accelerated < plain, (accelerated, plain)
