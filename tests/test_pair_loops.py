"""The vectorised pair loops against a NumPy brute force over all pairs.

The λ, Δp and XSPH loops read each neighbour list in whole vectors of LANES slots and mask out
the slots past the count; they recompute W and ∇W from positions. Here random points are packed
into the middle of a tiny tank (compressed 3-4x, so the lists grow past their first capacity,
and away from the walls, so no wall term enters), the list slots past each count hold index 0
(a real particle: an unmasked slot would show), and density, λ, Δp (with s_corr) and the XSPH
velocity change are compared with NumPy sums over all pairs within h. So are the λ passes that
reuse the substep's first denominators (the error target's default): the density-only loop, and
the refresh of a particle compressed past REFRESH_ABOVE.
"""

import numpy as np
import pytest

from pbf_cli.scene.parse import parse_scene
from pbf_cli.solver import model as M

from tiny_scenes import TINY_2D, TINY_3D, to_toml

BOXES = {2: (TINY_2D, 0.10, 0.25), 3: (TINY_3D, 0.07, 0.23)}


def _pairs(pos, h):
    r = pos[:, None, :] - pos[None, :, :]
    dist = np.sqrt((r * r).sum(-1))
    near = (dist < h) & ~np.eye(len(pos), dtype=bool)
    return r, dist, near


def _brute_force(sim, s):
    """Over all pairs, from the solver's predicted positions in its internal (cell) order:
    (near, W, grad W times V0, density ratio, denominators sum_k |grad_k C_i|^2 + epsilon, lambda)."""
    model, dim = sim.model, sim.scene.dim
    x = s.predicted.to_numpy().astype(np.float64)
    h, V = model.h, model.rest_volume
    r, dist, near = _pairs(x, h)
    w = np.where(near, M.kernel_value(model.kernel, dist, dim, h), 0.0)
    unit = np.where(near[..., None], r / np.where(near, dist, 1.0)[..., None], 0.0)
    grad = -V * np.where(near, M.kernel_grad_mag(model.kernel, dist, dim, h), 0.0)[..., None] * unit
    density = s.self_density + V * w.sum(1)
    grad_sum = grad.sum(1)
    denominators = (grad * grad).sum((1, 2)) + (grad_sum * grad_sum).sum(1) + model.epsilon
    return near, w, grad, density, denominators, -np.maximum(density - 1.0, 0.0) / denominators


@pytest.mark.parametrize("dim", [2, 3])
def test_pair_loops_match_brute_force(taichi_cpu, dim):
    from pbf_cli.sim.runner import Simulation
    from pbf_cli.solver.grid import LANES

    spec, lo, hi = BOXES[dim]
    sim = Simulation(parse_scene(to_toml(spec)))
    s, grid, model = sim.solver, sim.solver.grid, sim.model
    first_capacity = grid.capacity
    rng = np.random.default_rng(7)
    positions = rng.uniform(lo, hi, size=(sim.n, dim)).astype(np.float32)
    velocities = rng.normal(0.0, 0.1, size=(sim.n, dim)).astype(np.float32)
    s.set_state(positions, velocities)
    s.predicted.copy_from(s.positions)
    grid.build(s.predicted, s.reorder_particles)
    assert grid.capacity > first_capacity and grid.capacity % LANES == 0
    grid.neighbours.fill(0)  # poison every slot, then rebuild: slots past the counts keep 0
    grid.find_neighbours(s.predicted, grid.neighbours)

    s.compute_lambdas(grid.neighbours, True)
    x = s.predicted.to_numpy().astype(np.float64)  # internal (cell) order, as the solver sees it
    V = model.rest_volume
    near, w, grad, density, _, lambdas = _brute_force(sim, s)
    assert density.mean() > 2.0  # compressed: every lambda is active
    np.testing.assert_allclose(s.density_ratio.to_numpy(), density, rtol=2e-5)
    np.testing.assert_allclose(s.lambdas.to_numpy(), lambdas, rtol=2e-4)

    s_corr = -s.terms.tensile_k * s.tensile_scale * (w / s.tensile_ref) ** s.terms.tensile_n
    weight = np.where(near, lambdas[:, None] + lambdas[None, :] + s_corr, 0.0)
    deltas = (weight[..., None] * grad).sum(1)
    s.lambdas.from_numpy(lambdas.astype(np.float32))  # Δp from exactly these λ
    s.apply_position_deltas(grid.neighbours, 0, 1, 1.0)
    got = s.deltas.to_numpy()
    np.testing.assert_allclose(got, deltas, rtol=1e-3, atol=1e-4 * np.abs(deltas).max())

    s.predicted.from_numpy(x.astype(np.float32))
    s.density_ratio.from_numpy(density.astype(np.float32))
    v = s.velocities.to_numpy().astype(np.float64)
    s.apply_xsph_viscosity(grid.neighbours)
    coef = V / np.maximum(density, 1e-3)[None, :] * w
    dv = s.terms.viscosity_c * (coef[..., None] * (v[None, :, :] - v[:, None, :])).sum(1)
    np.testing.assert_allclose(s.velocities.to_numpy() - v, dv, rtol=1e-3,
                               atol=1e-4 * np.abs(dv).max())


# Random points at about rest density (2D: as many as fill the box at the rest spacing), at
# least h from every wall: some particles compressed past REFRESH_ABOVE, some not. In 3D the
# tank is too small for that away from its walls: the packed box of BOXES, most past it.
REUSE_BOXES = {2: (TINY_2D, 0.06, 0.34), 3: (TINY_3D, 0.07, 0.23)}


@pytest.mark.parametrize("dim", [2, 3])
def test_lambda_passes_with_reused_denominators_match_brute_force(taichi_cpu, dim):
    import copy

    from pbf_cli.sim.runner import Simulation
    from pbf_cli.solver.tuning import REFRESH_ABOVE

    spec, lo, hi = REUSE_BOXES[dim]
    spec = copy.deepcopy(spec)
    spec["solver"]["reuse_denominators"] = True
    sim = Simulation(parse_scene(to_toml(spec)))
    s, grid = sim.solver, sim.solver.grid
    assert s.reuse_denominators
    rng = np.random.default_rng(11)
    positions = rng.uniform(lo, hi, size=(sim.n, dim)).astype(np.float32)
    s.set_state(positions, np.zeros_like(positions))
    s.predicted.copy_from(s.positions)
    grid.build(s.predicted, s.reorder_particles)
    _, _, _, density, denominators, lambdas = _brute_force(sim, s)
    refreshed = density > 1.0 + REFRESH_ABOVE
    clear = np.abs(density - 1.0 - REFRESH_ABOVE) > 1e-4  # float32 cannot tell the others
    assert refreshed.any() and (~refreshed & (density > 1.0) & clear).any() if dim == 2 \
        else refreshed.mean() > 0.5

    s.compute_lambdas(grid.neighbours, True)  # a substep's first pass stores the denominators
    np.testing.assert_allclose(s.denominators.to_numpy(), denominators, rtol=2e-4)
    np.testing.assert_allclose(s.lambdas.to_numpy(), lambdas, rtol=2e-4, atol=1e-12)

    # A later pass: each density from the pair loop; the stored denominator (made twice the
    # true one here) where the particle is compressed by at most REFRESH_ABOVE, and where it
    # is compressed more, the denominator recomputed and stored again.
    s.denominators.from_numpy((2.0 * denominators).astype(np.float32))
    s.compute_lambdas(grid.neighbours, False)
    np.testing.assert_allclose(s.density_ratio.to_numpy(), density, rtol=2e-5)
    expected = np.where(refreshed, denominators, 2.0 * denominators)
    np.testing.assert_allclose(s.denominators.to_numpy()[clear], expected[clear], rtol=2e-4)
    np.testing.assert_allclose(s.lambdas.to_numpy()[clear], (lambdas * denominators / expected)[clear],
                               rtol=2e-4, atol=1e-12)
