"""Water that comes and goes, the run's side: when and where each emitter's layers enter, the
particle budget, and the books (initial + emitted - removed = present, and the energy that
came in and went out, for the guard).

An emitter is a piston on its surface (solver/boundary.py): it runs ahead of the surface at
the scheduled speed, and each time it has moved one spacing on, it steps back and a new layer
of the emitter's lattice (geometry/emitters.py) enters behind it, half a spacing ahead of the
surface (where a wall's first lattice layer sits), with the emitter's velocity; so the fluid
arrives at rest density and the inflow is rho0 * speed * area, whatever the pressure ahead of
it. Ids: the initial fluid has 0..n-1, each emitted particle the next id, in emitter order and
then layer order, so they are the same on every run. All of it is in the snapshot, so an error-
target redo, a checkpoint and a resume continue exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import SceneError
from ..geometry.emitters import (
    emitted_distance,
    footprint,
    layer_offsets,
    planned_count,
    surface_axes,
)
from ..scene.schema import Scene
from ..solver.model import resolve_cfl
from .guard import MAX_CFL

NOZZLE_DEPTH = 2.0  # spacings behind an emitter's surface that its piston reaches
# Layers enter this many spacings apart along the normal. At exactly one spacing a jet sits on
# the edge of the unilateral density constraint (C = 0 on the lattice): rounding woke it near
# the nozzle and each layer passed more to the next (a 2D jet fanned out at 0.2-0.5 m/s
# sideways within 1 s; docs/decisions.md, "Emitters"). 0.5 % keeps it asleep; the mass flow is
# that much under rho0 * speed * area (measured, README).
LAYER_PITCH = 1.005


class BudgetReached(RuntimeError):
    """The emitters need more particles than fluid.max_particles holds (when_full = "stop")."""


@dataclass(frozen=True)
class EmitterPlan:
    name: str
    offsets: np.ndarray  # one layer's points about the centre (P, dim)
    normal: np.ndarray
    planned: int  # the most it can put in over the scene

    @property
    def per_layer(self) -> int:
        return len(self.offsets)


@dataclass(frozen=True)
class FlowPlan:
    emitters: tuple[EmitterPlan, ...]
    capacity: int  # particles the solver's fields hold
    derived: bool  # capacity from the rule (initial + what the emitters can put in)
    outlets: int  # sinks + open faces


def plan_flow(scene: Scene, initial: int, spacing: float) -> FlowPlan:
    """Each emitter's lattice and schedule, and the particle budget; SceneError (exit 2) for
    what needs the spacing to see: an emitter with no lattice point, one outside the domain,
    one too fast for the CFL bound, a budget its schedule must exceed."""
    src, d = scene.source, spacing
    duration = scene.scene.frames / scene.scene.fps
    s = scene.solver
    cfl = resolve_cfl(s.cfl, False)  # no second level where the count changes (no coarse grid)
    plans = []
    for k, e in enumerate(scene.emitters):
        key = f"emitter[{k}]"
        offsets = layer_offsets(e, d)
        if len(offsets) == 0:
            raise SceneError(src, f"{key}.{e.kind}", f"the surface holds no lattice point at "
                             f"spacing {d:g} m; make it at least one spacing across")
        contact = 0.5 * d
        for t_key, centre in ((f"{key}.{e.kind}.centre", e.centre),) + tuple(
                (f"{key}.keyframes[{j}]", c) for j, (_, c) in enumerate(e.keyframes)):
            # where a layer's centres enter: half a spacing ahead of the surface
            pts = np.asarray(centre) + offsets + contact * np.asarray(e.normal)
            lo, hi = pts.min(axis=0), pts.max(axis=0)
            for a in range(scene.dim):
                if lo[a] < scene.domain.min[a] + contact - 1e-9 * d or \
                        hi[a] > scene.domain.max[a] - contact + 1e-9 * d:
                    raise SceneError(src, t_key, f"the emitter's surface reaches outside the "
                                     f"domain on axis {'xyz'[a]} (its points span "
                                     f"{lo[a]:.6g}..{hi[a]:.6g} m, particles stay half a "
                                     f"spacing inside {scene.domain.min[a]:g}.."
                                     f"{scene.domain.max[a]:g})")
        fastest = e.max_speed
        frame_dt = 1.0 / scene.scene.fps
        if cfl is not None and fastest * frame_dt / s.max_substeps > cfl * d:
            raise SceneError(src, f"{key}.speed", f"{fastest:g} m/s needs more than "
                             f"solver.max_substeps ({s.max_substeps}) substeps a frame to keep "
                             f"CFL {cfl:g}; raise solver.max_substeps or lower the speed")
        if cfl is None and fastest * frame_dt / s.substeps > MAX_CFL * d:
            raise SceneError(src, f"{key}.speed", f"{fastest:g} m/s moves "
                             f"{fastest * frame_dt / s.substeps / d:.2g} spacings a substep at "
                             f"{s.substeps} fixed substeps (the guard stops past {MAX_CFL:g}); "
                             f"raise solver.substeps or lower the speed")
        plans.append(EmitterPlan(e.name, offsets, np.asarray(e.normal, dtype=np.float64),
                                 planned_count(e, d, duration, LAYER_PITCH)))
    outlets = len(scene.sinks) + len(scene.domain.open)
    needed = initial + sum(p.planned for p in plans)
    f = scene.fluid
    if f.max_particles is None:
        capacity, derived = max(needed, initial, 1), True
    else:
        capacity, derived = f.max_particles, False
        if initial > capacity:
            raise SceneError(src, "fluid.max_particles", f"the initial fluid alone has "
                             f"{initial} particles, more than the budget {capacity}")
        if outlets == 0 and needed > capacity and f.when_full == "stop":
            raise SceneError(src, "fluid.max_particles", f"the emitters' schedules put in "
                             f"{needed - initial} particles on top of the initial {initial} "
                             f"({needed} in all, nothing leaves), more than the budget "
                             f"{capacity}; raise it, or set fluid.when_full = \"stop_emitting\"")
    return FlowPlan(tuple(plans), capacity, derived, outlets)


def nozzles(scene: Scene, spacing: float):
    """The emitters' surfaces as the boundary reads them (solver/flow.py's Nozzle)."""
    from ..solver.flow import Nozzle

    out = []
    for e in scene.emitters:
        axes = tuple(tuple(float(x) for x in a) for a in surface_axes(e.normal))
        out.append(Nozzle(e.kind, tuple(float(x) for x in e.normal), axes,
                          footprint(e, spacing), NOZZLE_DEPTH * spacing))
    return out


def outside_nozzles(scene: Scene, spacing: float, positions: np.ndarray) -> np.ndarray:
    """Which seeded positions lie outside every emitter's nozzle and its half-spacing contact
    band (the block over its footprint from NOZZLE_DEPTH spacings behind the surface to the
    piston, at the surface at the start): a lattice point in there would be pushed onto its
    neighbours."""
    keep = np.ones(len(positions), dtype=bool)
    c = 0.5 * spacing
    for e in scene.emitters:
        n = np.asarray(e.normal, dtype=np.float64)
        r = positions - np.asarray(e.centre, dtype=np.float64)
        s = r @ n
        inside = (s > -NOZZLE_DEPTH * spacing - c) & (s < c)
        half = footprint(e, spacing)
        if e.kind == "disk":
            lateral = r - s[:, None] * n[None, :]
            inside &= (lateral * lateral).sum(axis=1) < (half[0] + c) ** 2
        else:
            for axis, h in zip(surface_axes(e.normal), half):
                inside &= np.abs(r @ axis) < h + c
        keep &= ~inside
    return keep


def outlets(scene: Scene):
    from ..solver.flow import Outlet

    return [Outlet("box", s.box_min, s.box_max) if s.kind == "box" else
            Outlet("ball", s.centre, (s.radius,)) for s in scene.sinks]


def open_faces(scene: Scene) -> tuple[tuple[int, int], ...]:
    return tuple(("xyz".index(f[0]), 1 if f[1] == "+" else -1) for f in scene.domain.open)


def outlet_names(scene: Scene) -> list[str]:
    return [s.name for s in scene.sinks] + [f"open {f}" for f in scene.domain.open]


@dataclass
class FlowBooks:
    """What changes as the run goes: the pistons, the counts and the energy ledger."""

    pistons: np.ndarray  # per emitter: how far its piston is ahead of the surface [m]
    emitted: np.ndarray  # per emitter, since the run's start
    removed: np.ndarray  # per outlet, since the run's start
    next_id: int
    initial: int
    energy_in: float = 0.0  # per unit mass [J/kg]: what emitted fluid brought
    energy_out: float = 0.0  # and what removed fluid took away
    full: bool = False  # emission stopped at the budget (when_full = "stop_emitting")
    warnings: list = field(default_factory=list)

    def copy(self) -> "FlowBooks":
        return FlowBooks(self.pistons.copy(), self.emitted.copy(), self.removed.copy(),
                         self.next_id, self.initial, self.energy_in, self.energy_out, self.full,
                         list(self.warnings))

    def as_arrays(self) -> dict[str, np.ndarray]:
        """For the checkpoint (flow_* keys)."""
        return {"flow_pistons": self.pistons.astype(np.float64),
                "flow_emitted": self.emitted.astype(np.int64),
                "flow_removed": self.removed.astype(np.int64),
                "flow_counters": np.array([self.next_id, self.initial, int(self.full)],
                                          dtype=np.int64),
                "flow_energy": np.array([self.energy_in, self.energy_out], dtype=np.float64)}

    @classmethod
    def from_arrays(cls, a: dict) -> "FlowBooks":
        c = [int(x) for x in a["flow_counters"]]
        return cls(np.asarray(a["flow_pistons"], dtype=np.float64).copy(),
                   np.asarray(a["flow_emitted"], dtype=np.int64).copy(),
                   np.asarray(a["flow_removed"], dtype=np.int64).copy(), c[0], c[1],
                   float(a["flow_energy"][0]), float(a["flow_energy"][1]), bool(c[2]))


class Flow:
    """Drives a solver's emitters and outlets substep by substep (Simulation owns one)."""

    def __init__(self, scene: Scene, plan: FlowPlan, spacing: float, initial: int):
        self.scene, self.plan, self.d = scene, plan, spacing
        self.gravity = np.asarray(scene.solver.gravity, dtype=np.float64)
        k = len(scene.emitters)
        # the piston starts at the surface: the first layer enters once it has pushed the
        # fluid ahead one spacing on (so a block seeded against the emitter is not overlapped)
        self.books = FlowBooks(np.zeros(k), np.zeros(k, dtype=np.int64),
                               np.zeros(plan.outlets, dtype=np.int64), initial, initial)

    @property
    def emitted(self) -> int:
        return int(self.books.emitted.sum())

    @property
    def removed(self) -> int:
        return int(self.books.removed.sum())

    def boundary_speed(self) -> float:
        """The fastest an emitter moves fluid (its speed plus its centre's motion)."""
        from ..geometry.motion import keyframe_speed

        return max((e.max_speed + (keyframe_speed(e.keyframes) if e.keyframes else 0.0)
                    for e in self.scene.emitters), default=0.0)

    def before_substep(self, solver, t0: float, t1: float) -> None:
        """Advances each piston over [t0, t1]; every spacing it has moved on, a layer enters
        (appended to the solver); then the pistons and centres go to the boundary."""
        if not self.scene.emitters:
            return
        b, dt = self.books, t1 - t0
        centres = []
        for k, (e, p) in enumerate(zip(self.scene.emitters, self.plan.emitters)):
            c0, c1 = np.asarray(e.centre_at(t0)), np.asarray(e.centre_at(t1))
            centres.append(c1)
            v_now = e.speed_at(t1)
            left = None if e.count is None else e.count - int(b.emitted[k])
            if left is not None and left <= 0:
                continue
            b.pistons[k] += emitted_distance(e, t0, t1)  # exact for the linear schedule
            pitch = LAYER_PITCH * self.d
            layers = int(math.floor(b.pistons[k] / pitch + 1e-9))
            if b.full:  # emission stopped at the budget: the piston waits at one pitch
                b.pistons[k] = min(b.pistons[k], pitch)
                continue
            if layers == 0:
                continue
            b.pistons[k] -= layers * pitch
            velocity = v_now * p.normal + (c1 - c0) / dt
            for j in range(layers):  # oldest first: the one further on
                s = b.pistons[k] + (layers - 1 - j) * pitch + 0.5 * self.d
                pts = c1 + p.offsets + s * p.normal
                if left is not None:
                    pts = pts[: max(left, 0)]
                    left -= len(pts)
                if not self._room(solver, len(pts), e.name):
                    break
                self._append(solver, k, pts, velocity)
        self._send(solver, centres)

    def send_nozzles(self, solver, t: float) -> None:
        """The emitters' surfaces and pistons at time t to the boundary."""
        if self.scene.emitters:
            self._send(solver, [np.asarray(e.centre_at(t)) for e in self.scene.emitters])

    def _send(self, solver, centres) -> None:
        solver.boundary.set_nozzles(np.array(centres), self.books.pistons)

    def _room(self, solver, k: int, name: str) -> bool:
        if solver.live_count + k <= solver.n:
            return True
        if self.scene.fluid.when_full == "stop":
            raise BudgetReached(f"the particle budget fluid.max_particles = {solver.n} is "
                                f"reached ({solver.live_count} live, emitter {name!r} adds "
                                f"{k} more); raise it, or set fluid.when_full = "
                                f"\"stop_emitting\"")
        if not self.books.full:
            self.books.full = True
            self.books.warnings.append(f"the particle budget fluid.max_particles = {solver.n}"
                                       f" is reached: the emitters stop (fluid.when_full = "
                                       f"\"stop_emitting\")")
        return False

    def _append(self, solver, k: int, pts: np.ndarray, velocity: np.ndarray) -> None:
        b = self.books
        n = len(pts)
        if n == 0:
            return
        vel = np.broadcast_to(velocity, pts.shape)
        ids = np.arange(b.next_id, b.next_id + n, dtype=np.int64)
        solver.append_particles(pts, vel, ids)
        b.next_id += n
        b.emitted[k] += n
        b.energy_in += n * 0.5 * float(velocity @ velocity) - float((pts @ self.gravity).sum())

    def after_substep(self, solver) -> None:
        removed, energy = solver.remove_outflow()
        if len(removed):
            self.books.removed += removed
            self.books.energy_out += energy

    def balance(self, present: int) -> dict:
        """The books for the manifest: they must close (initial + emitted - removed =
        present)."""
        b = self.books
        names = outlet_names(self.scene)
        return {"initial": b.initial, "emitted": self.emitted, "removed": self.removed,
                "present": present,
                "emitted_by": {e.name: int(n) for e, n in zip(self.scene.emitters, b.emitted)},
                "removed_by": {name: int(n) for name, n in zip(names, b.removed)}}


def describe_flow(scene: Scene, layout, mass: float, memory: int) -> list[str]:
    """`pbf validate`'s lines for each emitter (area, flow, the particles it needs), sink and
    open face, and the budget."""
    d = layout.spacing
    plan = plan_flow(scene, layout.particles, d)
    unit = "m^2" if scene.dim == 3 else "m"
    flow_unit = "m^3/s" if scene.dim == 3 else "m^2/s"
    lines = []
    for e, p in zip(scene.emitters, plan.emitters):
        on_lattice = p.per_layer * d ** (scene.dim - 1)
        v = e.max_speed
        when = f"{e.start:g} s .. {'end' if e.stop is None else f'{e.stop:g} s'}"
        lines.append(f"emitter:     {e.name}: {e.kind} of {e.area:.4g} {unit} ({p.per_layer} "
                     f"particles a layer, {on_lattice:.4g} {unit} on the lattice), up to "
                     f"{v:g} m/s = {on_lattice * v:.4g} {flow_unit} = "
                     f"{p.per_layer * v / d:.4g} particles/s, {when}"
                     + (f", at most {e.count}" if e.count is not None else "")
                     + f"; needs up to {p.planned} particles")
    for s in scene.sinks:
        lines.append(f"sink:        {s.name}: {s.kind} of {s.volume:.4g} "
                     f"{'m^3' if scene.dim == 3 else 'm^2'}")
    for f in scene.domain.open:
        lines.append(f"open face:   {f} (fluid that crosses it is removed)")
    rule = ("initial + what the emitters can put in" if plan.derived else
            "fluid.max_particles")
    lines.append(f"budget:      {plan.capacity} particles ({rule}; at the budget: "
                 f"{scene.fluid.when_full}); memory for it about {memory / 2**20:.0f} MiB")
    return lines
