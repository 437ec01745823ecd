"""Every solid the fluid touches, behind the three calls the solver's passes make.

- `terms(x)`: the density a particle gets from the solid beyond the boundary, and the gradient
  of its constraint with respect to its own position (the mirrored-lattice wall model);
- `project(x_from, x_to, pid, tick, iteration)`: a moved position put back into the fluid's
  space, at least half a spacing off every solid;
- `friction(x, v, dt)`: the wall shear on the layer touching a wall (when switched on).

The tank walls are an axis-aligned box whose faces the pusher moves (`set_walls`). Walls: each
wall contributes the density of the mirrored lattice beyond it, a table of lattice sums over the
lateral lattice as a function of the distance to the wall (model.wall_tables), with edges and
corners by inclusion-exclusion; a particle's centre is kept half a spacing off each wall, where
that lattice puts it. Knows nothing of files: it receives numbers and arrays.
"""


import math

import numpy as np
import taichi as ti

from .kernels import hash_u32, hash_unit
from .model import WALL_TABLE_SIZE, Model

WALL_CONTACT = 0.5  # a particle's centre stays this many spacings off a solid


@ti.data_oriented
class Boundary:
    def __init__(self, model: Model, domain_min, domain_max, seed: int = 0,
                 boundary_jitter: float = 0.0, wall_friction=None):
        dim = model.dim
        self.dim = dim
        self.h, self.spacing = float(model.h), float(model.spacing)
        self.rest_volume = float(model.rest_volume)
        self.seed = int(seed) & 0xFFFFFFFF
        self.jitter = float(boundary_jitter) * self.spacing
        # A particle's centre stays half a spacing off a wall: where the mirrored lattice puts it.
        self.contact = WALL_CONTACT * self.spacing
        self.wall_layers = max(int(math.ceil(model.h / model.spacing - 0.5)), 1)
        self.use_friction = wall_friction is not None
        self.friction_cf = float(wall_friction or 0.0)
        vec = ti.types.vector(dim, ti.f32)
        self.box_lo = ti.field(vec, ())
        self.box_hi = ti.field(vec, ())
        self.wall_table = ti.field(ti.f32, (2 * dim, WALL_TABLE_SIZE))
        self.wall_table.from_numpy(np.concatenate([model.wall_density, model.wall_gradient])
                                   .astype(np.float32))
        self._walls = None
        self.set_walls(domain_min, domain_max)

    def set_walls(self, lo, hi) -> None:
        walls = (tuple(float(x) for x in lo), tuple(float(x) for x in hi))
        if walls != self._walls:  # a field write from Python costs a launch: only on a change
            self.box_lo[None], self.box_hi[None] = walls
            self._walls = walls

    # ------------------------------------------------------------------ the interface
    @ti.func
    def terms(self, x):
        """(density ratio, grad_{x} C) the solids add at x."""
        return self.wall_terms(x)

    @ti.func
    def project(self, x_from, x_to, pid, tick, iteration):
        """x_to put back at least half a spacing off every solid (x_from: where it came from)."""
        return self.project_into_box(x_to, pid, tick, iteration)

    @ti.func
    def friction(self, x, v, dt):
        if ti.static(self.use_friction):
            v = self.wall_friction(x, v, dt)
        return v

    # ------------------------------------------------------------------ the tank walls
    @ti.func
    def wall_lookup(self, row, rho):
        """Linear interpolation in a wall table (row c: density, dim + c: gradient)."""
        u = ti.min(rho / self.h, 1.0) * (WALL_TABLE_SIZE - 1)
        k = ti.min(ti.cast(u, ti.i32), WALL_TABLE_SIZE - 2)
        f = u - k
        return self.wall_table[row, k] * (1.0 - f) + self.wall_table[row, k + 1] * f

    @ti.func
    def wall_terms(self, x):
        """Density and grad C of the mirrored lattice beyond the walls (inclusion-exclusion over
        the walls within reach, so an edge or corner region is counted once)."""
        lo, hi = self.box_lo[None], self.box_hi[None]
        dist = ti.Vector.zero(ti.f32, self.dim)
        side = ti.Vector.zero(ti.f32, self.dim)
        near = 0
        for a in ti.static(range(self.dim)):
            s_lo, s_hi = x[a] - lo[a], hi[a] - x[a]
            dist[a] = ti.max(s_lo, 0.0)
            side[a] = 1.0
            if s_hi < s_lo:
                dist[a] = ti.max(s_hi, 0.0)
                side[a] = -1.0
            if dist[a] + 0.5 * self.spacing < self.h:
                near |= 1 << a
        density = 0.0
        grad = ti.Vector.zero(ti.f32, self.dim)
        if near != 0:
            layers = ti.static(self.wall_layers)
            for mask in range(1, 1 << self.dim):
                if mask & near == mask:
                    bits, sign = 0, -1.0
                    for a in ti.static(range(self.dim)):
                        if (mask >> a) & 1:
                            bits, sign = bits + 1, -sign
                    for combo in range(layers**self.dim):
                        offset = ti.Vector.zero(ti.f32, self.dim)
                        rho_sq, valid, rest = 0.0, True, combo
                        for a in ti.static(range(self.dim)):
                            layer = rest % layers
                            rest //= layers
                            if (mask >> a) & 1:
                                r_a = dist[a] + (0.5 + layer) * self.spacing
                                offset[a] = side[a] * r_a
                                rho_sq += r_a * r_a
                            elif layer != 0:
                                valid = False
                        if valid and rho_sq < self.h * self.h:
                            rho = ti.sqrt(rho_sq)
                            c = self.dim - bits
                            density += sign * self.wall_lookup(c, rho)
                            grad -= sign * self.wall_lookup(self.dim + c, rho) * offset / rho
        return self.rest_volume * density, self.rest_volume * grad

    @ti.func
    def wall_jitter(self, pid, tick, iteration, axis: ti.template()):
        """Inward jitter from a hash of (seed, iteration, particle, substep, axis): no RNG state,
        and no wrap before 2^32 substeps."""
        jitter = 0.0
        if ti.static(self.jitter > 0.0):
            seed = hash_u32(ti.u32(self.seed) ^ hash_u32(ti.u32(iteration)))
            jitter = self.jitter * hash_unit(seed, ti.u32(pid), ti.u32(tick), ti.u32(axis))
        return jitter

    @ti.func
    def project_into_box(self, x, pid, tick, iteration):
        """Projects a position back inside the walls, jittered inward by a counter-based hash."""
        lo, hi = self.box_lo[None], self.box_hi[None]
        for a in ti.static(range(self.dim)):
            if x[a] < lo[a] + self.contact:
                x[a] = lo[a] + self.contact + self.wall_jitter(pid, tick, iteration, a)
            if x[a] > hi[a] - self.contact:
                x[a] = hi[a] - self.contact - self.wall_jitter(pid, tick, iteration, a)
        return x

    @ti.func
    def wall_friction(self, x, v, dt):
        """Wall shear tau = rho c_f |v_t|^2 on the layer one spacing thick touching a wall:
        dv_t/dt = -c_f |v_t| v_t / d, integrated implicitly (unconditionally stable). Walls move
        only along their normals, so v_t is already relative to the wall."""
        lo, hi = self.box_lo[None], self.box_hi[None]
        for a in ti.static(range(self.dim)):
            if x[a] - lo[a] < self.spacing or hi[a] - x[a] < self.spacing:
                normal = v[a]
                v[a] = 0.0
                v = v / (1.0 + self.friction_cf * v.norm() * dt / self.spacing)
                v[a] = normal
        return v
