"""Water that comes and goes, the solver's side: particles appended (an emitter's layer) and
removed (sinks and open faces), in a fixed order whatever the thread count.

The solver's fields are allocated for `capacity` particles; the first `count` are live
(PBFSolver.live()). A layer is appended at the end; removal marks every particle whose centre
is in a sink or beyond an open face (in parallel: a mark is a particle's own), then one thread
moves the survivors down in order, so the order that follows is the same on every run. The
energy the removed particles take away is summed in that serial loop (float64, fixed order).
Where and when a layer enters is sim/flow.py's; the piston that keeps fluid out of the nozzle
is the boundary's (boundary.py). None of this exists in a scene without them (ti.static)."""


from dataclasses import dataclass

import numpy as np
import taichi as ti


@dataclass(frozen=True)
class Nozzle:
    """An emitter's surface as the boundary reads it (static: compiled into the kernels)."""

    kind: str  # "rectangle", "disk", "segment"
    normal: tuple[float, ...]
    axes: tuple[tuple[float, ...], ...]  # u (, v)
    half: tuple[float, ...]  # half sizes along the axes, or (radius,)
    depth: float  # how far behind the surface the piston reaches [m]

    def as_static(self):
        return (self.kind, self.normal, self.axes, self.half, self.depth)


@dataclass(frozen=True)
class Outlet:
    """A sink: a box (lo, hi) or a ball (centre, radius)."""

    kind: str  # "box" or "ball"
    a: tuple[float, ...]  # box min / ball centre
    b: tuple[float, ...]  # box max / (radius,)


@ti.data_oriented
class FlowPhases:
    """Part of PBFSolver when its count can change (`self.dynamic`)."""

    def _allocate_flow(self, count: int, outlets, open_faces) -> None:
        self.count = ti.field(ti.i32, ())
        self.count[None] = count
        self.live_count = count  # the host's copy: every change goes through here
        self.outlets = tuple((o.kind, o.a, o.b) for o in outlets)
        self.n_sinks = len(self.outlets)
        self.open_faces = tuple(open_faces)  # (axis, side)
        self.n_outlets = len(self.outlets) + len(self.open_faces)
        if self.n_outlets:
            self.gone = ti.field(ti.i32, self.n)  # 0: stays; k + 1: leaves through outlet k
            self.removed_by = ti.field(ti.i32, self.n_outlets)
            self.removed_energy = ti.field(ti.f64, ())  # per unit mass [J/kg], summed in order

    def append_particles(self, positions: np.ndarray, velocities: np.ndarray,
                         ids: np.ndarray) -> None:
        """A layer of new particles after the live ones (the caller checked the capacity)."""
        k = len(positions)
        if k == 0:
            return
        self.write_appended(np.ascontiguousarray(positions, dtype=np.float32),
                            np.ascontiguousarray(velocities, dtype=np.float32),
                            np.ascontiguousarray(ids, dtype=np.int32), self.live_count, k)
        self.live_count += k
        self.count[None] = self.live_count

    @ti.kernel
    def write_appended(self, x: ti.types.ndarray(), v: ti.types.ndarray(),
                       ids: ti.types.ndarray(), start: ti.i32, k: ti.i32):
        for m in range(k):
            i = start + m
            for a in ti.static(range(self.dim)):
                self.positions[i][a] = x[m, a]
                self.predicted[i][a] = x[m, a]
                self.velocities[i][a] = v[m, a]
            self.ids[i] = ids[m]
            self.density_ratio[i] = 1.0

    def remove_outflow(self) -> tuple[np.ndarray, float]:
        """Removes every particle in a sink or beyond an open face. Returns (removed per
        outlet, energy per unit mass they took away); zeros when none left."""
        if not self.n_outlets:
            return np.zeros(0, dtype=np.int64), 0.0
        leaving = int(self.mark_outflow())
        if leaving == 0:
            return np.zeros(self.n_outlets, dtype=np.int64), 0.0
        self.compact_survivors()
        self.live_count = int(self.count[None])
        return self.removed_by.to_numpy().astype(np.int64), float(self.removed_energy[None])

    @ti.func
    def outlet_of(self, x):
        """1 + the first outlet x is in (sinks, then open faces), else 0."""
        hit = 0
        for k in ti.static(range(self.n_sinks)):
            kind, a, b = ti.static(self.outlets[k])
            inside = True
            if ti.static(kind == "box"):
                for ax in ti.static(range(self.dim)):
                    inside = inside and x[ax] >= a[ax] and x[ax] <= b[ax]
            else:
                inside = (x - ti.Vector(a)).norm_sqr() <= b[0] * b[0]
            if hit == 0 and inside:
                hit = k + 1
        lo, hi = self.box_lo[None], self.box_hi[None]
        for f in ti.static(range(len(self.open_faces))):
            axis, side = ti.static(self.open_faces[f])
            beyond = x[axis] > hi[axis] if ti.static(side > 0) else x[axis] < lo[axis]
            if hit == 0 and beyond:
                hit = self.n_sinks + f + 1
        return hit

    @ti.kernel
    def mark_outflow(self) -> ti.i32:
        leaving = 0
        for i in range(self.count[None]):
            k = self.outlet_of(self.positions[i])
            self.gone[i] = k
            if k > 0:
                leaving += 1  # an integer reduction: order-free
        return leaving

    @ti.kernel
    def compact_survivors(self):
        """One thread: survivors keep their order; the removed counted and their energy
        (0.5 |v|^2 - g.x per unit mass) summed in index order."""
        ti.loop_config(serialize=True)
        for _ in range(1):
            g = ti.Vector(self.gravity)
            for k in ti.static(range(self.n_outlets)):
                self.removed_by[k] = 0
            self.removed_energy[None] = 0.0
            kept = 0
            for i in range(self.count[None]):
                k = self.gone[i]
                if k > 0:
                    self.removed_by[k - 1] += 1
                    v = ti.cast(self.velocities[i], ti.f64)
                    x = ti.cast(self.positions[i], ti.f64)
                    self.removed_energy[None] += 0.5 * v.dot(v) - ti.cast(g, ti.f64).dot(x)
                else:
                    self.positions[kept] = self.positions[i]
                    self.predicted[kept] = self.predicted[i]
                    self.velocities[kept] = self.velocities[i]
                    self.ids[kept] = self.ids[i]
                    self.density_ratio[kept] = self.density_ratio[i]
                    kept += 1
            self.count[None] = kept
