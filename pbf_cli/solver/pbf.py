"""Position Based Fluids (Macklin & Mueller 2013), one dimension-generic Taichi solver.

`step()` reads as Algorithm 1 of the paper. Optional terms (s_corr, XSPH, vorticity, the error
target) are compile-time switches (`ti.static`), so a scene that does not ask for them does not
pay for them. The physics layer never prints or writes files.

Choices that differ from the paper, and why:
- C_i = max(rho_i/rho0 - 1, 0) (unilateral, as in SPlisHSPlasH): a free surface is under-dense,
  and pulling it together is what makes the paper's s_corr necessary.
- epsilon is `relaxation` x the rest sum_k |grad C|^2: plain Jacobi PBF is unstable (largest
  eigenvalue of D^-1 J J^T at rest ~2.1 in 2D, ~2.8 in 3D), and a relative epsilon is scale-free.
- Walls contribute the density of the mirrored lattice beyond them (model.wall_tables), and
  a particle's centre is kept half a spacing off each wall (where that lattice puts it), so
  the bottom row neither stacks on the floor nor is over-compressed. The walls, the pusher
  and obstacles are the boundary (boundary.py): the passes call its terms(), project() and
  friction(), and every pass's neighbour loop is the one pair_sum().
- The default kernel is the cubic spline for both W and grad W (`solver.kernel = "cubic"`);
  the paper's poly6/spiky mix is `"poly6_spiky"`. With the mix, grad C is not the gradient of
  C, and a resting tank keeps boiling (README, "Kernel choice").
- Particles are reordered by cell every substep (better locality, fixed neighbour order).
- With `reuse_denominators` (the error target's default), only a substep's first lambda pass
  computes sum_k |grad_k C_i|^2 + epsilon; the later ones run a density-only pair loop with it,
  but for particles compressed past REFRESH_ABOVE. C is exact in every pass; only the Jacobi
  step's scaling is a little stale.
- With `coarse_correction` (the error target's default), the bulk of the compression is
  removed on a coarse grid before each substep's Jacobi loop (coarse.py); the loop then meets
  the same target from a better start. Not with obstacles, which the grid does not resolve
  (the scene refuses the key there).
- The loops over neighbour lists are branch-free and store nothing, so LLVM vectorises them;
  W and grad W are recomputed in each pass rather than cached per pair, because a store in
  the loop keeps it scalar (README, "Performance").
"""


import math
from dataclasses import dataclass

import numpy as np
import taichi as ti

from .boundary import Boundary
from .coarse import MEASURED_STRENGTH, STRENGTH, CoarseCorrection
from .grid import LANES, NeighbourGrid
from .kernels import cubic_pair, hash_unit, poly6_spiky_pair
from .model import (Model, coarse_fits, cubic_norm, kernel_grad_mag, kernel_value,
                    neighbour_capacity, poly6_norm, second_level_runs, spiky_grad_norm)


# Compression (mean, and of the most compressed particle) above which the Jacobi loop is not
# accelerated.
CHEBYSHEV_BELOW = 0.05
CHEBYSHEV_PEAK_BELOW = 0.1
# With reused denominators, a particle compressed past this in the current pass gets its
# denominator recomputed: its neighbours may have closed in since the substep's first pass, and
# a stale, too small denominator over-pushes (on the pass before, it let coincident pairs fly
# apart at 2.6x plain Jacobi's speed: tests/test_hard_cases.py).
REFRESH_ABOVE = 0.05
# With the coarse correction, once the mean target is met, a pass that the peak bound alone
# needs moves only the particles above it and LOCAL_RINGS rings of neighbours (and remeasures
# one ring more); one that takes less than LOCAL_MIN_GAIN off the peak hands over to a full
# pass (a cluster held in by still particles can settle into a balance with its peak above the
# bound, which only they can undo). Without a ring the peak stalled (3.07 full passes a
# substep against 1.79 with one ring, on a first version of the second level; two rings: each
# local pass cost twice as much, for no fewer full passes).
LOCAL_RINGS = 1
LOCAL_MIN_GAIN = 0.02


def _is_vector(value) -> bool:
    """Whether a Taichi expression is a vector (at compile time; Taichi raises on a scalar's
    shape)."""
    try:
        value.get_shape()
        return True
    except Exception:  # noqa: BLE001
        return False


# Fixed-point pair sums: a unit is FIXED_ONE (2^-23 resolution, like float32 near 1), truncated
# toward zero (at most 2^-23 units a term: a bias below 1e-5 on a sum of 60); an i32 sum holds
# +-256 units. The density and gradient terms are bounded by the kernel's maxima; the delta
# terms (lambda without bound in a blow-up) are clamped to +-FIXED_CLAMP units first.
FIXED_BITS = 23
FIXED_ONE = float(1 << FIXED_BITS)
FIXED_CLAMP = 64.0 * FIXED_ONE


@ti.func
def to_fixed(v, clamp: ti.template()):
    """v (already scaled to FIXED_ONE a unit) truncated to an integer (clamped if `clamp`)."""
    if ti.static(clamp):
        v = ti.min(ti.max(v, -FIXED_CLAMP), FIXED_CLAMP)
    return ti.cast(v, ti.i32)


@dataclass(frozen=True)
class Terms:
    """The optional physics a scene switches on; None = compiled out."""

    tensile_k: float | None = None
    tensile_n: int = 4
    tensile_dq: float = 0.2
    viscosity_c: float | None = None
    vorticity_epsilon: float | None = None
    track_error: bool = False  # accumulate mean compression each iteration (error target)
    wall_friction: float | None = None  # skin-friction coefficient c_f of the walls
    chebyshev_rho: float | None = None  # Chebyshev acceleration of the Jacobi loop (Wang 2015)
    reuse_denominators: bool = False  # a substep's later lambda passes reuse its first's
    coarse_correction: bool = False  # the bulk compression removed on a coarse grid first


@ti.data_oriented
class PBFSolver:
    def __init__(self, model: Model, n: int, gravity, domain_min, domain_max, terms: Terms,
                 seed: int = 0, boundary_jitter: float = 0.0, obstacles=()):
        dim = model.dim
        self.model, self.dim, self.n, self.terms = model, dim, n, terms
        self.h, self.spacing = float(model.h), float(model.spacing)
        self.rest_volume = float(model.rest_volume)
        self.epsilon = float(model.epsilon)
        self.use_cubic = model.kernel == "cubic"
        self.cubic_norm = float(cubic_norm(dim, model.h))
        self.poly6_norm = float(poly6_norm(dim, model.h))
        self.spiky_norm = float(spiky_grad_norm(dim, model.h))
        self.self_density = self.rest_volume * float(kernel_value(model.kernel, 0.0, dim, model.h))
        # Coincident particles are pushed apart as hard as the kernel ever pushes.
        samples = np.linspace(0.0, model.h, 257)
        self.tie_gradient = float(kernel_grad_mag(model.kernel, samples, dim, model.h).max())
        self.gravity = [float(g) for g in gravity]
        # The natural scale of each pair sum's components (fixed-point sums, pair_sum): the
        # density ratio; V0 grad W ~ 1/h; |V0 grad W|^2 ~ 1/h^2; a position delta ~ h.
        self.density_units = (1.0,)
        self.lambda_units = (1.0,) + (1.0 / self.h,) * dim + (1.0 / self.h ** 2,)
        self.delta_units = (self.h,) * dim
        self.seed = int(seed) & 0xFFFFFFFF
        self.use_tensile = terms.tensile_k is not None
        if self.use_tensile:
            r_sq = (terms.tensile_dq * model.h) ** 2
            self.tensile_ref = float(kernel_value(model.kernel, math.sqrt(r_sq), dim, model.h))
            # lambda is C / sum |grad C|^2 [m^2]: s_corr joins it as an equivalent constraint
            # value, mapped by the rest denominator (a bare k would be in 1/m, scale-bound).
            self.tensile_scale = float(1.0 / (model.rest_grad_sq + model.epsilon))

        self.positions = ti.Vector.field(dim, ti.f32, n)
        self.predicted = ti.Vector.field(dim, ti.f32, n)
        self.velocities = ti.Vector.field(dim, ti.f32, n)
        self.deltas = ti.Vector.field(dim, ti.f32, n)
        self.wall_gradients = ti.Vector.field(dim, ti.f32, n)
        self.scratch_positions = ti.Vector.field(dim, ti.f32, n)
        self.ids = ti.field(ti.i32, n)
        self.scratch_ids = ti.field(ti.i32, n)
        self.scratch_predicted = ti.Vector.field(dim, ti.f32, n)  # the reordering's copies
        self.scratch_velocities = ti.Vector.field(dim, ti.f32, n)
        self.lambdas = ti.field(ti.f32, n)
        self.reuse_denominators = terms.reuse_denominators
        if self.reuse_denominators:
            self.denominators = ti.field(ti.f32, n)  # sum_k |grad_k C_i|^2 + epsilon
        self.density_ratio = ti.field(ti.f32, n)
        self.compression_sum = ti.field(ti.i64, ())  # fixed point: integer sums are order-free
        self.compression_peak = ti.field(ti.f32, ())  # max is order-free too
        self.max_speed_sq = ti.field(ti.f32, ())
        self.use_chebyshev = terms.chebyshev_rho is not None
        if self.use_chebyshev:
            self.iterate_now = ti.Vector.field(dim, ti.f32, n)  # x^k
            self.iterate_before = ti.Vector.field(dim, ti.f32, n)  # x^(k-1)
        if terms.vorticity_epsilon is not None:
            self.vorticity = ti.Vector.field(3 if dim == 3 else 1, ti.f32, n)
        extent = [b - a for a, b in zip(domain_min, domain_max)]
        self.grid = NeighbourGrid(dim, n, model.h, domain_min, extent,
                                  capacity=neighbour_capacity(model.rest_neighbours))
        self.boundary = Boundary(model, domain_min, domain_max, seed=seed,
                                 boundary_jitter=boundary_jitter, wall_friction=terms.wall_friction,
                                 obstacles=obstacles)
        self.box_lo, self.box_hi = self.boundary.box_lo, self.boundary.box_hi
        self.coarse = None
        if terms.coarse_correction and coarse_fits(n, extent, model.h):
            self.coarse = CoarseCorrection(dim, n, model.h, model.spacing, domain_min, extent,
                                           self.boundary)
        # the same rule that resolves solver.cfl = "auto" (model.py)
        self.two_level = second_level_runs(terms.coarse_correction, n, extent, model.h)
        if self.two_level:
            self.marks = ti.field(ti.i32, n)  # a particle's ring around the peak (0: none)
            self.moving = ti.field(ti.i32, n)  # the particles a local pass moves, any order
            self.remeasured = ti.field(ti.i32, n)  # and those whose density that changes
            self.list_sizes = ti.field(ti.i32, 2)
        self.local_passes = 0  # the last substep's local peak passes (not in its corrections)
        self.tick = 0  # substeps taken: the counter the boundary jitter hashes

    # ------------------------------------------------------------------ state in and out
    def set_state(self, positions: np.ndarray, velocities: np.ndarray, ids: np.ndarray | None = None):
        self.positions.from_numpy(np.ascontiguousarray(positions, dtype=np.float32))
        self.velocities.from_numpy(np.ascontiguousarray(velocities, dtype=np.float32))
        if ids is None:
            ids = np.arange(self.n, dtype=np.int32)
        self.ids.from_numpy(np.ascontiguousarray(ids, dtype=np.int32))

    def set_walls(self, lo, hi) -> None:
        self.boundary.set_walls(lo, hi)

    def state(self) -> dict[str, np.ndarray]:
        """Positions, velocities and density ratios in particle-id order (float32)."""
        ids = self.ids.to_numpy()
        out = {}
        for name, f in (("positions", self.positions), ("velocities", self.velocities),
                        ("density_ratio", self.density_ratio)):
            a = f.to_numpy()
            b = np.empty_like(a)
            b[ids] = a
            out[name] = b
        return out

    def snapshot(self) -> dict:
        """The full state between substeps in *internal* (cell-sorted) order, plus the jitter
        counter: restoring exactly this continues a run bit for bit (checkpoints)."""
        return {"positions": self.positions.to_numpy(), "velocities": self.velocities.to_numpy(),
                "ids": self.ids.to_numpy(), "density_ratio": self.density_ratio.to_numpy(),
                "tick": self.tick}

    def restore(self, snap: dict) -> None:
        """Inverse of snapshot(); `predicted` equals `positions` after a committed substep."""
        self.set_state(snap["positions"], snap["velocities"], snap["ids"])
        self.predicted.copy_from(self.positions)
        self.density_ratio.from_numpy(np.ascontiguousarray(snap["density_ratio"], dtype=np.float32))
        self.tick = int(snap["tick"])

    # ------------------------------------------------------------------ the algorithm
    def step(self, dt: float, iterations: int, max_error: float | None = None,
             min_iterations: int = 1, max_peak: float | None = None) -> tuple[int, float, bool]:
        """One substep of Algorithm 1. Returns (corrections applied, last mean compression or -1,
        whether the error target was met; always True without one).

        With an error target, each pass computes lambda and measures the mean compression; the
        loop stops once at least `min_iterations` corrections are applied and the error is met,
        so the last lambda pass only measures and is not counted as an iteration. With
        `max_peak`, the target also asks that no particle be compressed by more than that. A
        loop that runs out of `iterations` has not met the target. With the coarse correction,
        the prediction is first moved by the coarse grid's solve of the committed state's bulk
        compression; from TWO_LEVEL_FROM particles, the first correction is the coarse solve of
        what the first pass measured above the target, and once the mean is met, what only the
        peak bound still asks is done by local passes (counted in `local_passes`, not in the
        corrections)."""
        coarse = self.coarse
        if coarse is not None:
            # the committed state's compression: the densities its last pass measured
            coarse.splat(self.positions, self.density_ratio)
        self.predict_positions(dt, self.tick)
        self.grid.build(self.predicted, self.reorder_particles)
        nbrs = self.grid.neighbours
        if coarse is not None:
            coarse.classify(0.0)
            if coarse.solve():
                coarse.displace(self.predicted, self.ids, self.tick, STRENGTH)
        used, error, met = 0, -1.0, max_error is None
        local, peak_before, self.local_passes = False, math.inf, 0
        rho = self.terms.chebyshev_rho
        if rho is not None:
            self.chebyshev_start()
            omega, k, last = 1.0, 0, math.inf
        for it in range(iterations):
            if local:
                self.compute_local_lambdas(nbrs)
            else:
                self.compute_lambdas(nbrs, it == 0 or not self.reuse_denominators)
            can_stop = max_error is not None and used >= min_iterations
            if rho is not None or can_stop or self.two_level:
                # Reading the sum is a sync and a launch: only where it is used.
                now = self.compression_sum[None] * 1e-9 / self.n
                peak = self.compression_peak[None]
            if rho is not None:
                # The safeguards (on order-free sums, so the same on any thread count): an
                # iteration that raised the mean compression restarts the schedule, and so
                # does a state compressed past CHEBYSHEV_BELOW (mean) or CHEBYSHEV_PEAK_BELOW
                # (any particle): the acceleration is built on
                # the linear regime near rest, and far from it (an over-packed start) it only
                # amplified the expansion (tests/test_hard_cases.py). So does a local pass.
                if now > last or now > CHEBYSHEV_BELOW or peak > CHEBYSHEV_PEAK_BELOW or local:
                    k = 0
                last = now
            if can_stop:
                error = now
                if error <= max_error and (max_peak is None or peak <= max_peak):
                    met = True
                    break
            if self.two_level and max_error is not None and max_peak is not None:
                stalled = local and peak > (1.0 - LOCAL_MIN_GAIN) * peak_before
                local = now <= max_error and peak > max_peak and not stalled
                peak_before = peak
            if local:
                self.select_local_pass(nbrs, max_peak)
                self.apply_local_deltas(nbrs, self.tick, it + 1)
                self.local_passes += 1
                continue
            # The first correction is the coarse grid's: the bulk of what the first pass
            # measured above the target (the loop is left the local rest).
            if self.two_level and used == 0 and self.solve_measured_bulk(max_error):
                coarse.displace(self.predicted, self.ids, self.tick, MEASURED_STRENGTH)
                used += 1
                continue
            if rho is not None:
                omega = 1.0 if k == 0 else (2.0 / (2.0 - rho * rho) if k == 1
                                            else 4.0 / (4.0 - rho * rho * omega))
                k += 1
            self.apply_position_deltas(nbrs, self.tick, it + 1, omega if rho is not None else 1.0)
            used += 1
        self.update_velocities(dt)
        if self.terms.vorticity_epsilon is not None:
            self.compute_vorticity(nbrs)
            self.apply_vorticity_confinement(nbrs, dt)
        if self.terms.viscosity_c is not None:
            self.apply_xsph_viscosity(nbrs)
        self.commit_positions()
        self.tick += 1
        return used, error, met

    def solve_measured_bulk(self, target: float | None) -> bool:
        """The coarse potential of the compression above `target` that the last lambda pass
        measured; False where no cell is compressed past it."""
        self.coarse.splat(self.predicted, self.density_ratio)
        self.coarse.classify(target or 0.0)
        return self.coarse.solve()

    def max_speed(self) -> float:
        """Largest particle speed now [m/s] (max is order-free: the same on any thread count)."""
        self.measure_max_speed_sq()
        return math.sqrt(max(float(self.max_speed_sq[None]), 0.0))

    def measure_density(self) -> None:
        """Density ratio of the committed positions (for output and metrics)."""
        self.compute_densities(self.grid.neighbours)

    # ------------------------------------------------------------------ maths (ti.func)
    @ti.func
    def tie_direction(self, i, j):
        """A unit vector, antisymmetric in (i, j), for exactly coincident particles."""
        lo, hi = ti.min(self.ids[i], self.ids[j]), ti.max(self.ids[i], self.ids[j])
        d = ti.Vector.zero(ti.f32, self.dim)
        for a in ti.static(range(self.dim)):
            d[a] = hash_unit(ti.u32(self.seed), ti.u32(lo), ti.u32(hi), ti.u32(a)) - 0.5
        d = d / ti.max(d.norm(), 1e-6)
        if self.ids[i] > self.ids[j]:
            d = -d
        return d

    @ti.func
    def pair_terms(self, r_sq):
        """(W, f) with grad W = f r for one pair: the hot loop's single square root."""
        w, f = 0.0, 0.0
        if ti.static(self.use_cubic):
            w, f = cubic_pair(r_sq, self.h, self.cubic_norm)
        else:
            w, f = poly6_spiky_pair(r_sq, self.h, self.poly6_norm, self.spiky_norm)
        return w, f

    @ti.func
    def neighbour_slot(self, nbrs: ti.template(), i, k, count):
        """Slot k of i's list, read in whole vectors: past the count it stands for i itself,
        and `live` is False so that the caller masks it out."""
        capacity = ti.static(nbrs.shape[0] // self.n)
        live = k < count
        return ti.select(live, nbrs[i * capacity + k], i), live

    @ti.func
    def pair_at(self, nbrs: ti.template(), x: ti.template(), i, k, count, xi):
        """Slot k of i's list as the vector loops use it: (j, live, r = xi - x_j, |r|^2, W, f)
        with grad W = f r."""
        j, live = self.neighbour_slot(nbrs, i, k, count)
        r = xi - x[j]
        r_sq = r.norm_sqr()
        w, f = self.pair_terms(r_sq)
        return j, live, r, r_sq, w, f

    @ti.func
    def padded(self, count):
        return (count + LANES - 1) // LANES * LANES

    @ti.func
    def is_tie(self, r_sq):
        """Exactly (or all but) coincident: grad W has no direction there."""
        return r_sq < (1e-6 * self.h) ** 2

    @ti.func
    def tie_gradient_of(self, i, j):
        return -self.tie_gradient * self.tie_direction(i, j)

    @ti.func
    def tensile_correction(self, w):
        """s_corr = -k (W(r) / W(dq))^n (eq. 13), from the pair's W."""
        ratio = w / self.tensile_ref
        return -self.terms.tensile_k * self.tensile_scale * ratio ** ti.static(self.terms.tensile_n)

    # ------------------------------------------------------------------ phases (ti.kernel)
    @ti.kernel
    def predict_positions(self, dt: ti.f32, tick: ti.u32):
        g = ti.Vector(self.gravity)
        for i in range(self.n):
            self.velocities[i] += dt * g
            x = self.positions[i] + dt * self.velocities[i]
            self.predicted[i] = self.boundary.project(self.positions[i], x, self.ids[i], tick, 0, True)

    @ti.kernel
    def project_state(self):
        """The positions put where the boundary admits them (lattice points seeded within half
        a spacing of an obstacle move out to it) before the first frame is written."""
        for i in range(self.n):
            self.positions[i] = self.boundary.project(self.positions[i], self.positions[i],
                                                      self.ids[i], 0, 0, False)

    def reorder_particles(self, order) -> None:
        self.reorder_by_cell(order)

    @ti.kernel
    def reorder_by_cell(self, order: ti.template()):
        """Particle state into cell order: one loop gathers every field, one copies it back
        (a loop per field and pass cost a dispatch each, ~35-80 us here)."""
        for k in range(self.n):
            self.scratch_positions[k] = self.positions[order[k]]
            self.scratch_predicted[k] = self.predicted[order[k]]
            self.scratch_velocities[k] = self.velocities[order[k]]
            self.scratch_ids[k] = self.ids[order[k]]
        for k in range(self.n):
            self.positions[k] = self.scratch_positions[k]
            self.predicted[k] = self.scratch_predicted[k]
            self.velocities[k] = self.scratch_velocities[k]
            self.ids[k] = self.scratch_ids[k]

    @ti.func
    def pair_sum(self, nbrs: ti.template(), x: ti.template(), i, acc, term: ti.template(),
                 ties: ti.template(), units: ti.template() = (), clamp: ti.template() = False):
        """acc + sum over i's neighbours of term(i, j, live, W_ij, grad W_ij, tie): the one pair
        loop of every pass. The loop over the list is branch-free and stores nothing, so LLVM
        vectorises it (slots past the count are masked by `live`, grad W is zero there and for
        coincident pairs). With `units` (one per component of acc: its natural scale), the sum
        is taken in fixed point, FIXED_BITS bits below each unit (terms clamped if `clamp`): integer sums are order-free,
        so LLVM vectorises the loop in strict IEEE arithmetic (backend.py, "portable") and the
        result is the same whatever the vector width; without, the float sum runs in slot
        order (scalar: the order is the source's). Coincident pairs have no gradient
        direction; they are rare and, when `ties`, a scalar loop afterwards adds them with a
        hashed antisymmetric direction (term called with tie=True)."""
        xi = x[i]
        count = self.grid.neighbour_count[i]
        n_ties = 0
        if ti.static(len(units) == 0):
            for k in range(self.padded(count)):
                j, live, r, r_sq, w, f = self.pair_at(nbrs, x, i, k, count, xi)
                acc += term(i, j, live, w, self.live_gradient(r, r_sq, f, live), False)
                if ti.static(ties):
                    n_ties += self.live_tie(r_sq, live)
        else:
            scale = ti.static([FIXED_ONE / u for u in units])
            width = ti.static(len(units))
            fixed = ti.Vector.zero(ti.i32, width)
            for k in range(self.padded(count)):
                j, live, r, r_sq, w, f = self.pair_at(nbrs, x, i, k, count, xi)
                t = term(i, j, live, w, self.live_gradient(r, r_sq, f, live), False)
                if ti.static(width == 1 and not _is_vector(t)):
                    fixed[0] += to_fixed(t * scale[0], clamp)
                else:
                    for a in ti.static(range(width)):
                        fixed[a] += to_fixed(t[a] * scale[a], clamp)
                if ti.static(ties):
                    n_ties += self.live_tie(r_sq, live)
            if ti.static(width == 1 and not _is_vector(acc)):
                acc += ti.cast(fixed[0], ti.f32) * (1.0 / scale[0])
            else:
                for a in ti.static(range(width)):
                    acc[a] += ti.cast(fixed[a], ti.f32) * (1.0 / scale[a])
        if ti.static(ties):
            if n_ties > 0:
                for k in range(count):
                    j, _, _, r_sq, w, _ = self.pair_at(nbrs, x, i, k, count, xi)
                    if self.is_tie(r_sq):
                        acc += term(i, j, True, w, self.tie_gradient_of(i, j), True)
        return acc

    @ti.func
    def lambda_term(self, i, j, live, w, g, tie: ti.template()):
        """(V0 W, V0 grad W, |V0 grad W|^2) of one pair, packed (density, grad C_i, sum |grad|^2)."""
        out = ti.Vector.zero(ti.f32, self.dim + 2)
        gv = self.rest_volume * g
        if ti.static(not tie):
            out[0] = ti.select(live, self.rest_volume * w, 0.0)
        for a in ti.static(range(self.dim)):
            out[1 + a] = gv[a]
        out[self.dim + 1] = gv.norm_sqr()
        return out

    @ti.func
    def full_constraint(self, nbrs: ti.template(), i, density, grad_i):
        """(density ratio, sum_k |grad_k C_i|^2 + epsilon) of particle i from its pair loop."""
        acc = ti.Vector.zero(ti.f32, self.dim + 2)
        acc[0] = density + self.self_density
        for a in ti.static(range(self.dim)):
            acc[1 + a] = grad_i[a]
        acc = self.pair_sum(nbrs, self.predicted, i, acc, self.lambda_term, True,
                            ti.static(self.lambda_units))
        grad = ti.Vector.zero(ti.f32, self.dim)  # grad_i C_i
        for a in ti.static(range(self.dim)):
            grad[a] = acc[1 + a]
        return acc[0], acc[self.dim + 1] + grad.norm_sqr() + self.epsilon

    @ti.func
    def reused_constraint(self, nbrs: ti.template(), i, density, grad_i):
        """full_constraint with the denominator of the substep's first pass: a density-only
        pair loop, ~40 % cheaper. A particle compressed past REFRESH_ABOVE has its denominator
        recomputed: its neighbours may have come closer since (stale, it would over-push)."""
        denominator = self.denominators[i]
        density_now = self.pair_sum(nbrs, self.predicted, i, density + self.self_density,
                                    self.density_term, False, ti.static(self.density_units))
        if density_now > 1.0 + REFRESH_ABOVE:
            density_now, denominator = self.full_constraint(nbrs, i, density, grad_i)
            self.denominators[i] = denominator
        return density_now, denominator

    @ti.func
    def update_lambda(self, nbrs: ti.template(), i, fresh: ti.template()):
        """lambda_i = -C_i / (sum_k |grad_k C_i|^2 + epsilon) (eq. 1, 8, 11); the solids'
        density and gradient come from the boundary. Returns C_i. With `reuse_denominators`,
        only the substep's first pass (`fresh`) computes every denominator."""
        density, grad_i = self.boundary.terms(self.predicted[i])
        self.wall_gradients[i] = grad_i
        denominator = 0.0
        if ti.static(fresh):
            density, denominator = self.full_constraint(nbrs, i, density, grad_i)
            if ti.static(self.reuse_denominators):
                self.denominators[i] = denominator
        else:
            density, denominator = self.reused_constraint(nbrs, i, density, grad_i)
        constraint = ti.max(density - 1.0, 0.0)
        self.density_ratio[i] = density
        self.lambdas[i] = -constraint / denominator
        return constraint

    @ti.kernel
    def compute_lambdas(self, nbrs: ti.template(), fresh: ti.template()):
        """Every particle's lambda, and the compression's sum and max (order-free)."""
        if ti.static(self.terms.track_error):
            self.compression_sum[None] = 0
            self.compression_peak[None] = 0.0
        for i in range(self.n):
            constraint = self.update_lambda(nbrs, i, fresh)
            if ti.static(self.terms.track_error):
                self.add_compression(constraint)

    @ti.func
    def add_compression(self, constraint):
        """Into the mean's fixed-point sum and the peak (both order-free)."""
        self.compression_sum[None] += ti.cast(constraint * 1e9, ti.i64)
        ti.atomic_max(self.compression_peak[None], constraint)

    @ti.kernel
    def select_local_pass(self, nbrs: ti.template(), peak: ti.f32):
        """The particles compressed past `peak` and LOCAL_RINGS rings of neighbours move; they
        and one ring more are remeasured. A mark is a particle's ring (1: itself past the
        peak); ring r + 1 is marked from ring r only where a particle has no mark yet, so
        concurrent stores store the same value, and each list entry is then handled on its
        own: the lists' order (atomic) changes nothing."""
        capacity = ti.static(nbrs.shape[0] // self.n)
        for i in range(self.n):
            self.marks[i] = ti.select(self.density_ratio[i] - 1.0 > peak, 1, 0)
        for ring in ti.static(range(1, LOCAL_RINGS + 2)):
            for i in range(self.n):
                if self.marks[i] == ring:
                    for k in range(self.grid.neighbour_count[i]):
                        j = nbrs[i * capacity + k]
                        if self.marks[j] == 0:
                            self.marks[j] = ring + 1
        for _ in range(1):  # a serial store between the parallel loops
            self.list_sizes[0] = 0
            self.list_sizes[1] = 0
        for i in range(self.n):
            ring = self.marks[i]
            if ring > 0 and ring <= LOCAL_RINGS + 1:
                self.moving[ti.atomic_add(self.list_sizes[0], 1)] = i
            if ring > 0:
                self.remeasured[ti.atomic_add(self.list_sizes[1], 1)] = i

    @ti.kernel
    def compute_local_lambdas(self, nbrs: ti.template()):
        """The remeasured particles' lambdas (every other one's is what a full pass would
        give: neither it nor a neighbour moved), then the compression of all from the ratios."""
        for k in range(self.list_sizes[1]):
            self.update_lambda(nbrs, self.remeasured[k], False)
        self.compression_sum[None] = 0
        self.compression_peak[None] = 0.0
        for i in range(self.n):
            self.add_compression(ti.max(self.density_ratio[i] - 1.0, 0.0))

    @ti.func
    def pair_weight(self, i, j, w):
        """lambda_i + lambda_j (+ s_corr) of eq. 12/14."""
        weight = self.lambdas[i] + self.lambdas[j]
        if ti.static(self.use_tensile):
            weight += self.tensile_correction(w)
        return weight

    @ti.func
    def delta_term(self, i, j, live, w, g, tie: ti.template()):
        return self.pair_weight(i, j, w) * (self.rest_volume * g)

    @ti.func
    def position_delta(self, nbrs: ti.template(), i):
        """dp_i = V0 sum_j (lambda_i + lambda_j + s_corr) grad W_ij, plus the solids (eq. 12,
        14). Only lambda_i acts through the fixed ghosts: the exact gradient of C_i. Mirroring
        lambda onto the ghosts (2 lambda_i) balances a uniform pressure but measurably pumped
        energy into a resting 3D tank; the half-spacing contact clamp keeps the bottom row
        where the lattice puts it instead."""
        dp = self.lambdas[i] * self.wall_gradients[i]
        return self.pair_sum(nbrs, self.predicted, i, dp, self.delta_term, True,
                             ti.static(self.delta_units), True)

    @ti.kernel
    def apply_position_deltas(self, nbrs: ti.template(), tick: ti.u32, iteration: ti.i32,
                              omega: ti.f32):
        """x_i += dp_i with the boundary projection (all dp first: Jacobi), and with
        Chebyshev on, the mix with the iterate before (omega)."""
        for i in range(self.n):
            self.deltas[i] = self.position_delta(nbrs, i)
        for i in range(self.n):
            x = self.boundary.project(self.predicted[i], self.predicted[i] + self.deltas[i],
                                      self.ids[i], tick, iteration, False)
            if ti.static(self.use_chebyshev):
                x = self.chebyshev_mix(i, x, omega, tick, iteration)
            self.predicted[i] = x

    @ti.kernel
    def apply_local_deltas(self, nbrs: ti.template(), tick: ti.u32, iteration: ti.i32):
        """apply_position_deltas for the moving particles only, plain Jacobi; the Chebyshev
        iterates follow them, so that a full pass after it mixes from here."""
        for k in range(self.list_sizes[0]):
            i = self.moving[k]
            self.deltas[i] = self.position_delta(nbrs, i)
        for k in range(self.list_sizes[0]):
            i = self.moving[k]
            x = self.boundary.project(self.predicted[i], self.predicted[i] + self.deltas[i],
                                      self.ids[i], tick, iteration, False)
            if ti.static(self.use_chebyshev):
                self.iterate_now[i] = x
                self.iterate_before[i] = x
            self.predicted[i] = x

    @ti.kernel
    def chebyshev_start(self):
        for i in range(self.n):
            self.iterate_now[i] = self.predicted[i]
            self.iterate_before[i] = self.predicted[i]

    @ti.func
    def chebyshev_mix(self, i, jacobi, omega, tick, iteration):
        """x^(k+1) = omega (Jacobi(x^k) - x^(k-1)) + x^(k-1) (Wang 2015), put back inside the
        boundary; part of the Delta p pass's last loop (a launch of its own cost 0.7 ms)."""
        now, before = self.iterate_now[i], self.iterate_before[i]
        x = omega * (jacobi - before) + before
        x = self.boundary.project(now, x, self.ids[i], tick, iteration, False)
        self.iterate_before[i] = now
        self.iterate_now[i] = x
        return x

    @ti.kernel
    def update_velocities(self, dt: ti.f32):
        for i in range(self.n):
            v = (self.predicted[i] - self.positions[i]) / dt
            self.velocities[i] = self.boundary.friction(self.predicted[i], v, dt)

    @ti.func
    def live_gradient(self, r, r_sq, f, live):
        """grad W = f r on a live slot of a non-coincident pair, else zero (the vector loops;
        coincident pairs are added by a scalar loop after them)."""
        return ti.select(live, ti.select(self.is_tie(r_sq), 0.0, f), 0.0) * r

    @ti.func
    def live_tie(self, r_sq, live):
        return ti.select(live, ti.select(self.is_tie(r_sq), 1, 0), 0)

    @ti.func
    def omega_term(self, i, j, live, w, g, tie: ti.template()):
        """V_j v_ij x grad_j W_ij (eq. 15), grad_j W_ij = -g; a scalar (z) in 2D."""
        v_ij = self.velocities[j] - self.velocities[i]
        vol = self.rest_volume / ti.max(self.density_ratio[j], 1e-3)
        term = ti.Vector.zero(ti.f32, 3 if ti.static(self.dim == 3) else 1)
        if ti.static(self.dim == 3):
            term = vol * v_ij.cross(-g)
        else:
            term[0] = vol * (v_ij[0] * -g[1] - v_ij[1] * -g[0])
        return term

    @ti.kernel
    def compute_vorticity(self, nbrs: ti.template()):
        """omega_i = sum_j V_j v_ij x grad_j W_ij (eq. 15)."""
        for i in range(self.n):
            omega = ti.Vector.zero(ti.f32, 3 if ti.static(self.dim == 3) else 1)
            self.vorticity[i] = self.pair_sum(nbrs, self.predicted, i, omega, self.omega_term,
                                              True)

    @ti.func
    def eta_term(self, i, j, live, w, g, tie: ti.template()):
        return self.rest_volume / ti.max(self.density_ratio[j], 1e-3) * self.vorticity[j].norm() * g

    @ti.kernel
    def apply_vorticity_confinement(self, nbrs: ti.template(), dt: ti.f32):
        """f_i = epsilon (N x omega_i), N = eta/|eta|, eta = grad |omega| (eq. 16)."""
        for i in range(self.n):
            eta = self.pair_sum(nbrs, self.predicted, i, ti.Vector.zero(ti.f32, self.dim),
                                self.eta_term, True)
            if eta.norm() > 1e-9:
                big_n = eta / eta.norm()
                omega = self.vorticity[i]
                force = ti.Vector.zero(ti.f32, self.dim)
                if ti.static(self.dim == 3):
                    force = big_n.cross(omega)
                else:
                    force = ti.Vector([big_n[1] * omega[0], -big_n[0] * omega[0]])
                self.deltas[i] = dt * self.terms.vorticity_epsilon * force
            else:
                self.deltas[i] = ti.zero(eta)
        for i in range(self.n):
            self.velocities[i] += self.deltas[i]

    @ti.func
    def xsph_term(self, i, j, live, w, g, tie: ti.template()):
        weight = ti.select(live, self.rest_volume / ti.max(self.density_ratio[j], 1e-3) * w, 0.0)
        return weight * (self.velocities[j] - self.velocities[i])

    @ti.kernel
    def apply_xsph_viscosity(self, nbrs: ti.template()):
        """v_i += c sum_j V_j (v_j - v_i) W_ij (eq. 17, volume-weighted)."""
        for i in range(self.n):
            dv = self.pair_sum(nbrs, self.predicted, i, ti.Vector.zero(ti.f32, self.dim),
                               self.xsph_term, False)
            self.deltas[i] = self.terms.viscosity_c * dv
        for i in range(self.n):
            self.velocities[i] += self.deltas[i]

    @ti.kernel
    def measure_max_speed_sq(self):
        self.max_speed_sq[None] = 0.0
        for i in range(self.n):
            ti.atomic_max(self.max_speed_sq[None], self.velocities[i].norm_sqr())

    @ti.kernel
    def commit_positions(self):
        for i in range(self.n):
            self.positions[i] = self.predicted[i]

    @ti.func
    def density_term(self, i, j, live, w, g, tie: ti.template()):
        return ti.select(live, self.rest_volume * w, 0.0)

    @ti.kernel
    def compute_densities(self, nbrs: ti.template()):
        for i in range(self.n):
            density, _ = self.boundary.terms(self.positions[i])
            density += self.self_density
            self.density_ratio[i] = self.pair_sum(nbrs, self.positions, i, density,
                                                   self.density_term, False,
                                                   ti.static(self.density_units))
