"""The frame loop: steps the solver, moves the pusher, measures, hands frames to an exporter.

No physics here and no argv: the CLI calls `Simulation`, progress goes out through a callback.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from . import metrics
from .layout import Layout, plan_layout, seed_positions
from .pusher import wall_position
from .scene import Scene
from .solver.model import Model, build_model


class SimulationError(RuntimeError):
    """The run blew up (non-finite or escaped particles); frames already written stay valid."""


@dataclass
class FrameReport:
    frame: int  # index of the frame just written
    last_frame: int
    time: float  # simulated seconds
    wall_seconds: float  # for this frame
    substeps: int  # used for this frame
    iterations: float  # mean constraint iterations per substep
    stats: dict[str, float] = field(default_factory=dict)


def terms_for(scene: Scene):
    from .solver.pbf import Terms

    s = scene.solver
    return Terms(
        tensile_k=s.tensile.k if s.tensile else None,
        tensile_n=s.tensile.n if s.tensile else 4,
        tensile_dq=s.tensile.dq if s.tensile else 0.2,
        viscosity_c=s.viscosity.c if s.viscosity else None,
        vorticity_epsilon=s.vorticity.epsilon if s.vorticity else None,
        track_error=True,  # the last iteration's mean compression is reported in both modes
        wall_friction=s.wall_friction.c_f if s.wall_friction else None,
    )


def local_origin(scene: Scene) -> np.ndarray:
    """Where the solver's coordinates start: domain.min for a domain far from the origin (more
    than twice its own size away), else 0, so that such scenes run exactly as they always did."""
    lo, hi = np.asarray(scene.domain.min, float), np.asarray(scene.domain.max, float)
    far = np.abs(np.concatenate([lo, hi])).max() > 2.0 * (hi - lo).max()
    return lo if far else np.zeros_like(lo)


class Simulation:
    """A scene being simulated; Taichi must be initialised before this is built."""

    def __init__(self, scene: Scene, layout: Layout | None = None):
        from .solver.pbf import PBFSolver

        self.scene = scene
        self.layout = layout or plan_layout(scene)
        s = scene.solver
        self.model: Model = build_model(scene.dim, self.layout.spacing, s.kernel_ratio, s.relaxation,
                                        s.kernel)
        positions, velocities = seed_positions(scene, self.layout)
        self.n = len(positions)
        # The solver works in coordinates local to the domain (float32 far from the origin would
        # lose its corrections); frames and checks see world coordinates.
        self.origin = local_origin(scene)
        lo, hi = self._local(scene.domain.min), self._local(scene.domain.max)
        self.solver = PBFSolver(self.model, self.n, s.gravity, lo, hi,
                                terms_for(scene), seed=scene.scene.seed,
                                boundary_jitter=s.boundary_jitter)
        self.solver.set_state(positions - self.origin, velocities)
        self.frame_dt = 1.0 / scene.scene.fps
        self.frame = 0
        self.time = 0.0
        self._move_walls(0.0)
        self.solver.grid.build(self.solver.positions, self.solver.reorder_particles)
        self.solver.measure_density()

    # ------------------------------------------------------------------ stepping
    def _move_walls(self, t: float) -> None:
        lo, hi = list(self.scene.domain.min), list(self.scene.domain.max)
        p = self.scene.pusher
        if p is not None:
            (hi if p.side > 0 else lo)[p.axis] = wall_position(p, t)
        self.solver.set_walls(self._local(lo), self._local(hi))

    def _local(self, world) -> list[float]:
        return [float(x - o) for x, o in zip(world, self.origin)]

    def substeps_for_frame(self, max_speed: float) -> int:
        s = self.scene.solver
        if s.cfl is None:
            return s.substeps
        # CFL: max speed x dt / spacing <= cfl; decided from the state at the frame's start.
        needed = math.ceil(max_speed * self.frame_dt / (s.cfl * self.layout.spacing) - 1e-9)
        return int(min(max(needed, s.substeps), s.max_substeps))

    def advance_frame(self, max_speed: float) -> tuple[int, float, float]:
        """Simulate one frame. Returns (substeps, mean iterations, last solver error)."""
        s = self.scene.solver
        substeps = self.substeps_for_frame(max_speed)
        dt = self.frame_dt / substeps
        iterations = s.max_iterations if s.max_density_error is not None else s.iterations
        total_iterations, error = 0, -1.0
        for k in range(substeps):
            t = (self.frame + (k + 1) / substeps) * self.frame_dt
            self._move_walls(t)
            used, error = self.solver.step(dt, iterations, s.max_density_error, s.min_iterations)
            total_iterations += used
        if error < 0.0:  # fixed iterations: the step does not read the sum, read it once here
            error = float(self.solver.compression_sum[None]) * 1e-9 / self.n
        self.frame += 1
        self.time = self.frame * self.frame_dt
        self.solver.measure_density()
        return substeps, total_iterations / substeps, error

    def state(self) -> dict[str, np.ndarray]:
        """Particles in id order, positions in world coordinates (float64 when shifted)."""
        state = self.solver.state()
        if self.origin.any():
            state["positions"] = state["positions"].astype(np.float64) + self.origin
        return state

    def snapshot(self) -> dict:
        """What a checkpoint holds: the solver's internal-order state (local coordinates, with
        their origin), frame, time and walls."""
        snap = self.solver.snapshot()
        snap.update(frame=self.frame, time=self.time, origin=tuple(float(x) for x in self.origin),
                    walls_min=tuple(float(x) for x in self.solver.box_lo.to_numpy() + self.origin),
                    walls_max=tuple(float(x) for x in self.solver.box_hi.to_numpy() + self.origin))
        return snap

    def restore(self, snap: dict) -> None:
        """Continue from a snapshot (a checkpoint): the next frames are bit-identical."""
        if snap["positions"].shape != (self.n, self.scene.dim):
            raise ValueError(f"checkpoint holds {snap['positions'].shape[0]} particles in "
                             f"{snap['positions'].shape[1]}D, the scene {self.n} in "
                             f"{self.scene.dim}D")
        shift = np.asarray(snap.get("origin", (0.0,) * self.scene.dim)) - self.origin
        if shift.any():  # written with another origin: same world positions, no longer bit-exact
            snap = {**snap, "positions": (snap["positions"] + shift).astype(np.float32)}
        self.solver.restore(snap)
        self.frame = int(snap["frame"])
        self.time = self.frame * self.frame_dt
        self._move_walls(self.time)

    def check_state(self, state: dict[str, np.ndarray]) -> None:
        pos = state["positions"]
        if not np.isfinite(pos).all() or not np.isfinite(state["velocities"]).all():
            bad = int(np.count_nonzero(~np.isfinite(pos).all(axis=1)))
            raise SimulationError(f"frame {self.frame}: the simulation blew up ({bad} particles "
                                  f"with non-finite positions); try more substeps")
        lo = np.asarray(self.scene.domain.min) - 1e-4 * self.layout.spacing
        hi = np.asarray(self.scene.domain.max) + 1e-4 * self.layout.spacing
        outside = int(np.count_nonzero(((pos < lo) | (pos > hi)).any(axis=1)))
        if outside:
            raise SimulationError(f"frame {self.frame}: {outside} particles escaped the domain")

    # ------------------------------------------------------------------ the loop
    def run(self, last_frame: int, write: Callable[[int, dict, dict], None],
            progress: Callable[[FrameReport], None] | None = None,
            write_from: int = 0, should_stop: Callable[[], bool] | None = None) -> None:
        """Simulate up to `last_frame`, calling write(frame, state, stats) for frames >= write_from."""
        state = self.state()
        if self.frame >= write_from and self.frame <= last_frame:
            self.check_state(state)
            write(self.frame, state, self.frame_stats(state, 0, 0.0, -1.0))
        while self.frame < last_frame:
            if should_stop is not None and should_stop():
                return
            t0 = time.perf_counter()
            max_speed = float(np.sqrt((state["velocities"] ** 2).sum(axis=1).max(initial=0.0)))
            substeps, iterations, error = self.advance_frame(max_speed)
            state = self.state()
            self.check_state(state)
            stats = self.frame_stats(state, substeps, iterations, error)
            if self.frame >= write_from:
                write(self.frame, state, stats)
            wall = time.perf_counter() - t0
            if progress is not None:
                progress(FrameReport(self.frame, last_frame, self.time, wall, substeps, iterations,
                                     stats))

    def frame_stats(self, state, substeps: int, iterations: float, error: float) -> dict:
        dt = self.frame_dt / substeps if substeps else self.frame_dt / self.scene.solver.substeps
        return metrics.frame_metrics(state, self.model, self.scene.fluid.rest_density, dt,
                                     substeps, iterations, error)
