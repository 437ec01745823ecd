"""A coarse-grid correction of the bulk compression, before a substep's Jacobi loop.

Jacobi moves a correction one kernel radius per pass, so a compression spread over the body of
the fluid (the state each substep starts from sits just under the error target everywhere) costs
many passes to remove. Here it is removed first on a grid of cells of CELL_RADII kernel radii:

1. the committed state's compression, per cell: C_c = the mean over the cell's particles of
   rho/rho0 - 1, within [0, CELL_COMPRESSION_CAP], from the densities the substep before
   measured (no extra pair pass);
2. SWEEPS Jacobi sweeps of lap(phi) = -C (phi = 0 in air: cells with few, under-dense
   particles; a cell whose centre is beyond a wall or the pusher is no neighbour: no flux);
3. every predicted position moved by STRENGTH x -grad phi of phi's multilinear interpolant
   (phi carried into solid cells from their open neighbours: no flux), and put back where the
   boundary admits it.

Not in scenes with obstacles (the scene refuses the key there): cells of 2h do not resolve an
obstacle's shape, and the coarse push slid particles round a submerged box's corners inside its contact distance and
left them compressed against it (tests/test_obstacles.py), with or without the cells that cut
the obstacle counted as solid.

The loop after it is the same loop to the same target: the grid only gives it a better start.
From model.TWO_LEVEL_FROM particles the grid also makes the loop's first correction, steps 1-3 on
the compression the loop's first pass measured above the error target (`classify(allowed)`).
Sums are integer (fixed point), so the result is the same on any thread count.
"""

import math

import taichi as ti

# The grid's size rules (which scenes it fits) live in model.py, where the runner and `pbf
# validate` (no Taichi) read them too: they decide solver.cfl = "auto".
from .model import CELL_RADII, coarse_shape

# The measured constants (sweeps, air cells, cap, strengths) are in tuning.py's table.
from .tuning import (  # noqa: F401
    AIR_BELOW,
    CELL_COMPRESSION_CAP,
    FLUID_FILL,
    SERIAL_BELOW_CELLS,
    STRENGTH,
    SWEEPS,
)

SWEEPS_PER_LAUNCH = 6  # even, and a divisor of SWEEPS
FIXED_POINT = 1e6  # density ratio to integer (order-free sums); |rho/rho0 - 1| < 2e3 fits i64


@ti.data_oriented
class CoarseCorrection:
    def __init__(self, dim: int, n: int, h: float, spacing: float, origin, extent, boundary):
        self.dim = dim
        self.cell = float(CELL_RADII * h)
        self.origin = [float(o) for o in origin]
        self.shape = coarse_shape(extent, h)
        self.fill = int(math.ceil(FLUID_FILL * (self.cell / spacing) ** dim))
        self.serial = n / (self.cell / spacing) ** dim < SERIAL_BELOW_CELLS
        self.boundary = boundary
        self.count = ti.field(ti.i32, self.shape)
        self.total = ti.field(ti.i64, self.shape)
        self.kind = ti.field(ti.i32, self.shape)  # 0 air, 1 fluid, 2 solid
        self.source = ti.field(ti.f32, self.shape)  # C h_c^2
        self.phi = ti.field(ti.f32, self.shape)
        self.phi_next = ti.field(ti.f32, self.shape)
        # The fluid cells, listed: the sweeps visit only them (most of a domain is air). Their
        # order follows the threads, but a Jacobi sweep reads only the sweep before, so the
        # result does not.
        self.fluid_cells = ti.Vector.field(dim, ti.i32, math.prod(self.shape))
        self.n_fluid = ti.field(ti.i32, ())
        self.solid_cells = ti.Vector.field(dim, ti.i32, math.prod(self.shape))  # any order too
        self.n_solid = ti.field(ti.i32, ())
        self.has_source = ti.field(ti.i32, ())  # any cell compressed (max: order-free)

    @ti.func
    def cell_of(self, x):
        c = ti.Vector.zero(ti.i32, self.dim)
        for a in ti.static(range(self.dim)):
            c[a] = ti.min(ti.max(ti.cast(ti.floor((x[a] - self.origin[a]) / self.cell), ti.i32),
                                 0), self.shape[a] - 1)
        return c

    @ti.kernel
    def splat(self, positions: ti.template(), density_ratio: ti.template()):
        """Particles and the sum of rho/rho0 - 1 per cell (integer: order-free)."""
        for c in ti.grouped(self.count):
            self.count[c] = 0
            self.total[c] = 0
        for i in positions:
            c = self.cell_of(positions[i])
            ti.atomic_add(self.count[c], 1)
            ti.atomic_add(self.total[c], ti.cast((density_ratio[i] - 1.0) * FIXED_POINT, ti.i64))

    @ti.kernel
    def classify(self, allowed: ti.f32):
        """Air, fluid or solid (centre beyond a wall or the pusher), C h_c^2 with C the cell's
        compression above `allowed`, and the list of fluid cells."""
        self.n_fluid[None] = 0
        self.n_solid[None] = 0
        self.has_source[None] = 0
        for c in ti.grouped(self.count):
            centre = ti.Vector.zero(ti.f32, self.dim)
            for a in ti.static(range(self.dim)):
                centre[a] = self.origin[a] + (c[a] + 0.5) * self.cell
            mean = ti.cast(self.total[c], ti.f32) / (FIXED_POINT * ti.max(self.count[c], 1))
            kind = 0
            if self.count[c] >= self.fill or (self.count[c] > 0 and mean >= -AIR_BELOW):
                kind = 1
            if self.boundary.beyond_walls(centre):
                kind = 2
            self.kind[c] = kind
            source = ti.select(kind == 1, ti.min(ti.max(mean - allowed, 0.0), CELL_COMPRESSION_CAP),
                               0.0)
            self.source[c] = source * self.cell * self.cell
            self.phi[c] = 0.0
            self.phi_next[c] = 0.0
            if kind == 2:
                self.solid_cells[ti.atomic_add(self.n_solid[None], 1)] = c
            if kind == 1:
                self.fluid_cells[ti.atomic_add(self.n_fluid[None], 1)] = c
                if source > 0.0:
                    ti.atomic_max(self.has_source[None], 1)

    @ti.func
    def open_neighbours(self, phi: ti.template(), c):
        """(sum of phi, count) over c's face neighbours inside the grid and not solid (air
        counts, with phi = 0): the discrete Laplacian's stencil with no flux into solids."""
        acc, n = 0.0, 0
        for a in ti.static(range(self.dim)):
            for sign in ti.static((-1, 1)):
                nb = c
                nb[a] += sign
                if 0 <= nb[a] < self.shape[a]:
                    if self.kind[nb] != 2:
                        acc += phi[nb]
                        n += 1
        return acc, n

    @ti.func
    def sweep(self, src: ti.template(), dst: ti.template()):
        """One Jacobi sweep over the fluid cells (air and solid cells stay 0 in both)."""
        for k in range(self.n_fluid[None]):
            c = self.fluid_cells[k]
            acc, n = self.open_neighbours(src, c)
            dst[c] = (acc + self.source[c]) / ti.max(n, 1)

    @ti.kernel
    def sweep_all(self):
        """All SWEEPS Jacobi sweeps of lap(phi) = -C (phi -> phi_next -> phi ...), then phi into
        the solid cells, in one thread and one launch: the fluid cells are few (about 800 in
        `dam_break_3d`, 16 us a sweep), and a parallel loop per sweep cost a dispatch and a
        barrier each (35-80 us here). A sweep reads only the sweep before, so the result is
        the parallel sweeps' bit for bit."""
        ti.loop_config(serialize=True)
        for _ in range(SWEEPS // 2):
            self.sweep(self.phi, self.phi_next)
            self.sweep(self.phi_next, self.phi)
        ti.loop_config(serialize=True)
        for k in range(self.n_solid[None]):
            self.extend_into_solid(self.solid_cells[k])

    @ti.kernel
    def sweep_some(self):
        """SWEEPS_PER_LAUNCH parallel Jacobi sweeps, for grids with many fluid cells. A kernel
        of all SWEEPS, unrolled, took seconds to compile in every scene."""
        for _ in ti.static(range(SWEEPS_PER_LAUNCH // 2)):
            self.sweep(self.phi, self.phi_next)
            self.sweep(self.phi_next, self.phi)

    @ti.func
    def extend_into_solid(self, c):
        """A solid cell takes the mean phi of its open neighbours, so that the interpolated
        gradient has no part into the solid (no flux; with phi = 0 there, it pushed the fluid
        against the solid and left it compressed there)."""
        acc, n = self.open_neighbours(self.phi, c)
        self.phi[c] = acc / ti.max(n, 1)

    @ti.kernel
    def extend_into_solids(self):
        for k in range(self.n_solid[None]):
            self.extend_into_solid(self.solid_cells[k])

    def solve(self) -> bool:
        """phi from the sources; False (nothing to move, nothing done) where no cell is
        compressed: a small or spread-out fluid, whose cells are all under-dense on average,
        pays two launches for the coarse step, not the sweeps."""
        if self.has_source[None] == 0:
            return False
        if self.serial:
            self.sweep_all()
            return True
        for _ in range(SWEEPS // SWEEPS_PER_LAUNCH):
            self.sweep_some()
        self.extend_into_solids()
        return True

    @ti.func
    def gradient(self, x):
        """grad of phi's multilinear interpolant between cell centres (edge cells repeated)."""
        u = ti.Vector.zero(ti.f32, self.dim)
        base = ti.Vector.zero(ti.i32, self.dim)
        for a in ti.static(range(self.dim)):
            t = (x[a] - self.origin[a]) / self.cell - 0.5
            base[a] = ti.min(ti.max(ti.cast(ti.floor(t), ti.i32), -1), self.shape[a] - 1)
            u[a] = t - base[a]
        grad = ti.Vector.zero(ti.f32, self.dim)
        for corner in ti.static(ti.grouped(ti.ndrange(*([2] * self.dim)))):
            c = base + corner
            for a in ti.static(range(self.dim)):
                c[a] = ti.min(ti.max(c[a], 0), self.shape[a] - 1)
            value = self.phi[c]
            for a in ti.static(range(self.dim)):
                term = value * (1.0 if corner[a] else -1.0) / self.cell
                for b in ti.static(range(self.dim)):
                    if ti.static(b != a):
                        term *= u[b] if corner[b] else 1.0 - u[b]
                grad[a] += term
        return grad

    @ti.kernel
    def displace(self, predicted: ti.template(), ids: ti.template(), tick: ti.u32,
                 strength: ti.f32):
        """x -= strength grad phi, put back where the boundary admits it."""
        for i in predicted:
            x = predicted[i] - strength * self.gradient(predicted[i])
            predicted[i] = self.boundary.project(predicted[i], x, ids[i], tick, 0, False)
