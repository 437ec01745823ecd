"""Physics invariants on small scenes: count constant, all finite, all inside the walls (and the
pusher), a resting tank at rest density and off the floor, free fall at g."""

import numpy as np
import pytest

from pbf_cli.geometry.motion import wall_position
from pbf_cli.scene.parse import parse_scene

from tiny_scenes import FALLING_2D, PLAIN_2D, TINY_2D, TINY_3D, to_toml


def _simulation(data):
    from pbf_cli.sim.runner import Simulation

    return Simulation(parse_scene(to_toml(data)))


@pytest.mark.parametrize("base", [TINY_2D, TINY_3D], ids=["2d", "3d"])
def test_count_finite_and_inside_with_every_term_and_a_pusher(taichi_cpu, base):
    """Tensile, XSPH, vorticity and a moving wall on; the pusher squeezes the fluid."""
    sim = _simulation(base)
    n, dim = sim.n, sim.scene.dim
    lo, hi = np.array(sim.scene.domain.min), np.array(sim.scene.domain.max)
    tol = 1e-5 * sim.layout.spacing
    first = sim.state()["positions"].copy()
    max_speed = 0.0
    for _ in range(15):  # 0.25 s: the pusher travels in by a sixth of the tank
        sim.advance_frame()
        state = sim.state()
        pos, vel, rho = state["positions"], state["velocities"], state["density_ratio"]
        assert pos.shape == (n, dim) and vel.shape == (n, dim) and rho.shape == (n,)
        assert np.isfinite(pos).all() and np.isfinite(vel).all() and np.isfinite(rho).all()
        assert (pos >= lo - tol).all() and (pos <= hi + tol).all()
        wall = wall_position(sim.scene.pusher, sim.time)
        assert wall < hi[0]
        assert (pos[:, 0] <= wall + tol).all(), "a particle is behind the moving wall"
        assert rho.max() < 1.5
        max_speed = float(np.linalg.norm(vel, axis=1).max())
        assert max_speed < 3.0  # a wall moving at 0.4 m/s into water at rest: no explosion
        sim.check_state(state)
    ids = sim.solver.ids.to_numpy()
    assert sorted(ids.tolist()) == list(range(n))  # reordering by cell lost nobody
    assert np.abs(pos - first).max() > 0.1 * sim.layout.spacing  # it did move
    assert wall_position(sim.scene.pusher, sim.time) < hi[0] - 0.1 * (hi[0] - lo[0])


def test_resting_tank_stays_at_rest_density_and_off_the_floor(taichi_cpu):
    """A shallow layer at rest for 0.5 s: mean density ratio within a few % of 1, the part whose
    kernel does not reach the surface within 1 %, no particle stacked on the floor."""
    sim = _simulation(PLAIN_2D)
    d, h = sim.layout.spacing, sim.model.h
    depth = sim.scene.fluid.blocks[0].max[1]
    max_speed = 0.0
    for _ in range(30):
        sim.advance_frame()
        state = sim.state()
        max_speed = float(np.linalg.norm(state["velocities"], axis=1).max())
    pos, rho = state["positions"], state["density_ratio"]
    assert len(pos) == sim.n == 100
    assert abs(rho.mean() - 1.0) < 0.03
    deep = pos[:, 1] < depth - h
    assert deep.sum() >= 20
    assert abs(rho[deep].mean() - 1.0) < 0.01
    assert rho.max() < 1.02
    assert (pos[:, 1] > 0.1 * d).all(), "particles stack on the floor"
    assert pos[:, 1].max() < depth + d  # settled, not boiling over
    assert max_speed < 0.5


def test_free_fall_accelerates_at_g(taichi_cpu):
    """A block hanging in mid-air: every particle's velocity is g t, its drop g dt^2 k(k+1)/2
    (semi-implicit Euler), for the first substeps before anything is touched."""
    sim = _simulation(FALLING_2D)
    g = 9.81
    dt = sim.frame_dt / sim.scene.solver.substeps
    start = sim.state()["positions"].astype(np.float64)
    for k in range(1, 7):
        sim.solver.step(dt, sim.scene.solver.iterations)
        state = sim.state()
        v = state["velocities"].astype(np.float64)
        drop = state["positions"][:, 1].astype(np.float64) - start[:, 1]
        assert np.allclose(v[:, 1], -g * k * dt, rtol=1e-3, atol=0)
        assert np.abs(v[:, 0]).max() < 1e-3 * g * k * dt
        assert np.allclose(drop, -g * dt * dt * k * (k + 1) / 2, rtol=1e-2, atol=0)
        assert np.allclose(state["positions"][:, 0], start[:, 0], atol=1e-6)
    assert start[:, 1].min() + drop.max() > 0.2  # nowhere near the floor


def test_blow_up_is_detected_with_the_frame(taichi_cpu):
    from pbf_cli.sim.runner import SimulationError

    sim = _simulation(PLAIN_2D)
    state = {k: v.copy() for k, v in sim.state().items()}
    sim.check_state(state)  # the seeded state is fine
    bad = {k: v.copy() for k, v in state.items()}
    bad["positions"][3, 1] = np.nan
    with pytest.raises(SimulationError, match="frame 0"):
        sim.check_state(bad)
    escaped = {k: v.copy() for k, v in state.items()}
    escaped["positions"][5, 0] = sim.scene.domain.max[0] + 0.1
    with pytest.raises(SimulationError, match="escaped"):
        sim.check_state(escaped)

