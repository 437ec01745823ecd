"""Validation against experiment: the dam break of Martin & Moyce (1952).

A column of liquid of width a and height 2a (n^2 = 2) stands against the left wall of a long tank
and is released at t = 0. The surge front's position Z = x_front / a is compared, as a function of
T = t sqrt(2 g / a), with the points Martin & Moyce measured. Everything is dimensionless: the time
step is chosen as a fixed fraction of the spacing over the shallow-water front speed 2 sqrt(2 g a),
so the same setup at another size or resolution is the same dimensionless problem.

No files are read; `write_outputs` writes the CSV and (with matplotlib) the plot.
"""

from __future__ import annotations

import csv
import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np

from ..scene.parse import parse_scene
from ..scene.schema import Scene

# --------------------------------------------------------------------------- the experiment

#: Martin, J. C. & Moyce, W. J. (1952), "Part IV. An experimental study of the collapse of liquid
#: columns on a rigid horizontal plane", Phil. Trans. R. Soc. Lond. A 244 (882), 312-324, Fig. 3,
#: n^2 = 2, a = 2.25 in: T = t sqrt(2g/a) and Z = x_front / a, as digitised in PySPH's examples
#: (pysph/examples/db_exp_data.py, `mm_data_2`).
EXPERIMENT_T = (0.832, 1.219, 1.997, 2.547, 3.345, 4.034, 4.418, 5.091, 5.685, 6.306, 6.822,
                7.439, 8.031, 8.633, 9.237)
EXPERIMENT_Z = (1.217, 1.474, 2.292, 2.995, 4.134, 4.944, 5.881, 6.980, 7.945, 8.966, 9.986,
                10.963, 11.977, 13.005, 13.970)
EXPERIMENT_A = 2.25 * 0.0254  # column width of that series [m]

#: Release-time offset in T. The experiment removed a gate, which takes a finite time to clear
#: the column, so its t = 0 precedes the effective release; gate-opened experiments are commonly
#: compared with the simulated curve delayed by a constant. 0.175 in T is the value one published
#: comparison uses. With the offset, the simulated front at T - 0.175 is compared with the
#: experiment at T.
RELEASE_OFFSET_T = 0.175

GRAVITY = 9.81  # [m/s^2]

# Targets of issue 4 for the mean relative front error (free-slip walls run ahead of experiment).
TARGET_NO_SHIFT = 0.15
TARGET_OFFSET = 0.05


def ritter_front(T: np.ndarray) -> np.ndarray:
    """Ritter's inviscid shallow-water front, Z = 1 + 2T: an upper bound on the experiment."""
    return 1.0 + 2.0 * np.asarray(T, dtype=np.float64)


# --------------------------------------------------------------------------- the setup


@dataclass(frozen=True)
class DamBreakSetup:
    """A Martin & Moyce dam break; every length is in units of a except `a` itself."""

    dim: int = 2
    resolution: int = 20  # particles across the column width a (spacing = a / resolution)
    a: float = EXPERIMENT_A  # column width [m]
    tank_length: float = 20.0  # in a (the front must not reach the far wall by t_end)
    tank_height: float = 3.0  # in a
    depth: float = 0.5  # 3D only: channel width along z, in a (free-slip side walls)
    t_end: float = 9.5  # last T simulated
    frame_T: float = 0.1  # T between samples of the front
    cfl: float = 1.0  # dt = cfl * spacing / (2 sqrt(2 g a)): a fixed dimensionless step (at most)
    substeps: int | None = None  # per frame; overrides cfl when given
    iterations: int = 4  # fixed-count mode, used when max_density_error is None
    max_density_error: float | None = 0.001  # mean compression target (None: fixed iterations)
    min_iterations: int = 1
    max_iterations: int = 50
    kernel_ratio: float = 2.0
    kernel: str = "cubic"  # solver.kernel: "cubic" or "poly6_spiky"
    viscosity: float | None = None  # XSPH c; None = off
    wall_friction: float | None = None  # skin-friction coefficient c_f of the walls; None = off

    @property
    def spacing(self) -> float:
        return self.a / self.resolution

    @property
    def time_unit(self) -> float:
        """Seconds per unit of T: sqrt(a / (2 g))."""
        return math.sqrt(self.a / (2.0 * GRAVITY))

    @property
    def fps(self) -> float:
        return 1.0 / (self.frame_T * self.time_unit)

    @property
    def frames(self) -> int:
        return int(math.ceil(self.t_end / self.frame_T - 1e-9))

    def substeps_per_frame(self) -> int:
        if self.substeps is not None:
            return self.substeps
        # dt in units of T: cfl * (d/a) / (front speed 2 sqrt(2ga) in units of sqrt(2ga)).
        dt_T = self.cfl / (2.0 * self.resolution)
        return max(int(math.ceil(self.frame_T / dt_T - 1e-9)), 1)


def dambreak_toml(s: DamBreakSetup) -> str:
    """The setup as a scene file (the public schema), so that it can also be run with `pbf run`."""
    a, d = s.a, s.spacing
    lo = [0.0, 0.0] + ([-0.5 * s.depth * a] if s.dim == 3 else [])
    hi = [s.tank_length * a, s.tank_height * a] + ([0.5 * s.depth * a] if s.dim == 3 else [])
    block_hi = [a, 2.0 * a] + ([0.5 * s.depth * a] if s.dim == 3 else [])
    gravity = [0.0, -GRAVITY] + ([0.0] if s.dim == 3 else [])
    if s.max_density_error is not None:
        # The same dimensionless step bounds each substep by CFL too (the front speed is about
        # the max speed), so `cfl` is one knob: the substeps' floor and the solver's bound.
        iterations = (f"max_density_error = {s.max_density_error!r}\n"
                      f"min_iterations = {s.min_iterations}\n"
                      f"max_iterations = {s.max_iterations}\n"
                      f"cfl = {s.cfl!r}\n")
    else:
        iterations = f"iterations = {s.iterations}\n"
    viscosity = f"[solver.viscosity]\nc = {s.viscosity!r}\n" if s.viscosity is not None else ""
    if s.wall_friction is not None:
        viscosity += f"[solver.wall_friction]\nc_f = {s.wall_friction!r}\n"
    return (
        f"[scene]\nname = \"martin_moyce_{s.dim}d_a{s.resolution}\"\ndimension = {s.dim}\n"
        f"frames = {s.frames}\nfps = {s.fps!r}\nseed = 0\n\n"
        f"[domain]\nmin = {toml_vector(lo)}\nmax = {toml_vector(hi)}\n\n"
        f"[fluid]\nspacing = {d!r}\nrest_density = 1000.0\n\n"
        f"[[fluid.block]]\nmin = {toml_vector(lo[:1] + [0.0] + lo[2:])}\nmax = {toml_vector(block_hi)}\n\n"
        f"[solver]\nsubsteps = {s.substeps_per_frame()}\n{iterations}"
        f"kernel = \"{s.kernel}\"\nkernel_ratio = {s.kernel_ratio!r}\ngravity = {toml_vector(gravity)}\n"
        f"\n{viscosity}"
    )


def toml_vector(v) -> str:
    return "[" + ", ".join(repr(float(x)) for x in v) + "]"


def dambreak_scene(s: DamBreakSetup) -> Scene:
    return parse_scene(dambreak_toml(s), f"<martin-moyce {s.dim}D a/{s.resolution}>")


# --------------------------------------------------------------------------- running


def front_x(positions: np.ndarray, spacing: float, gap: float) -> float:
    """The surge front along x: the furthest particle that is not a detached droplet.

    Walking in from the furthest particle, particles separated from the next one behind by more
    than `gap` (a kernel radius) are splash, not the front. Half a spacing is added: a particle
    stands for the cell of fluid around it, so the column starts exactly at x = a.
    """
    x = np.sort(positions[:, 0].astype(np.float64))[::-1]
    gaps = x[:-1] - x[1:]
    k = 0
    while k < len(gaps) and gaps[k] > gap:
        k += 1
    return float(x[k] + 0.5 * spacing)


@dataclass
class DamBreakResult:
    setup: DamBreakSetup
    particles: int
    T: np.ndarray  # samples of T (frame times)
    Z: np.ndarray  # front position / a at those times
    wall_seconds: float
    substeps: int  # total substeps taken
    iterations: int  # total constraint iterations taken
    mean_compression: float  # mean over frames of the per-frame mean compression
    max_compression: float  # max over frames of the per-frame max compression
    max_speed: float  # over frames [m/s]
    frames: list[dict] = field(default_factory=list)  # per-frame metrics
    # Timing without the first stepped frame, which pays for compiling the kernels:
    steady_wall_seconds: float = 0.0
    steady_simulated_seconds: float = 0.0
    steady_iterations: int = 0  # constraint iterations in those frames

    @property
    def simulated_seconds(self) -> float:
        return float(self.T[-1] * self.setup.time_unit)

    def errors(self, offset: float = 0.0) -> np.ndarray:
        """Relative error (Z_sim(T - offset) - Z_exp) / Z_exp at each experimental point."""
        return front_errors(self.T, self.Z, offset)

    def mean_error(self, offset: float = 0.0) -> float:
        return float(np.mean(np.abs(self.errors(offset))))


def front_errors(T: np.ndarray, Z: np.ndarray, offset: float = 0.0) -> np.ndarray:
    t_exp, z_exp = np.asarray(EXPERIMENT_T), np.asarray(EXPERIMENT_Z)
    if T[-1] < t_exp[-1] - 1e-9:
        raise ValueError(f"the simulated curve ends at T = {T[-1]:.3g}, before the last "
                         f"experimental point at T = {t_exp[-1]}")
    z_sim = np.interp(t_exp - offset, T, Z)
    return (z_sim - z_exp) / z_exp


def run_dambreak(s: DamBreakSetup, progress: Callable[[int, int, float, float], None] | None = None
                 ) -> DamBreakResult:
    """Simulate the setup (Taichi must be initialised). progress(frame, frames, T, Z) per frame."""
    from ..sim.runner import Simulation

    scene = dambreak_scene(s)
    sim = Simulation(scene)
    gap = sim.model.h
    T, Z, frames, stamps = [], [], [], []
    totals = {"substeps": 0, "iterations": 0.0, "steady_iterations": 0.0}

    def write(index: int, state: dict, stats: dict) -> None:
        stamps.append(time.perf_counter())
        if index >= 2:
            totals["steady_iterations"] += stats["iterations"] * stats["substeps"]
        T.append(index * s.frame_T)
        Z.append(front_x(state["positions"], sim.layout.spacing, gap) / s.a)
        frames.append(stats)
        totals["substeps"] += stats["substeps"]
        totals["iterations"] += stats["iterations"] * stats["substeps"]
        if progress is not None:
            progress(index, s.frames, T[-1], Z[-1])

    t0 = time.perf_counter()
    sim.run(s.frames, write)
    wall = time.perf_counter() - t0
    stepped = frames[1:] or frames
    return DamBreakResult(
        setup=s, particles=sim.n, T=np.array(T), Z=np.array(Z), wall_seconds=wall,
        substeps=totals["substeps"], iterations=int(round(totals["iterations"])),
        mean_compression=float(np.mean([f["mean_compression"] for f in stepped])),
        max_compression=float(max(f["max_compression"] for f in stepped)),
        max_speed=float(max(f["max_speed"] for f in stepped)), frames=frames,
        steady_wall_seconds=stamps[-1] - stamps[min(1, len(stamps) - 1)],
        steady_simulated_seconds=max(len(stamps) - 2, 0) * s.frame_T * s.time_unit,
        steady_iterations=int(round(totals["steady_iterations"])))


# --------------------------------------------------------------------------- reporting


def summary_lines(r: DamBreakResult) -> list[str]:
    s = r.setup
    e0, e1 = r.errors(0.0), r.errors(RELEASE_OFFSET_T)
    return [
        f"Martin & Moyce dam break, {s.dim}D, a = {s.a:g} m, spacing a/{s.resolution} "
        f"= {s.spacing:.4g} m, {r.particles} particles, "
        + (f"wall friction c_f = {s.wall_friction:g}" if s.wall_friction is not None
           else "free-slip walls"),
        f"  {r.substeps} substeps ({s.substeps_per_frame()} per frame, dt = "
        f"{1e3 * s.frame_T * s.time_unit / s.substeps_per_frame():.4g} ms), "
        f"{r.iterations / max(r.substeps, 1):.2f} iterations per substep, "
        f"{r.wall_seconds:.1f} s wall",
        f"  compression: mean {100 * r.mean_compression:.3f} %, max {100 * r.max_compression:.2f} %",
        f"  mean relative front error, no time shift:      {100 * np.mean(np.abs(e0)):.2f} % "
        f"(signed {100 * np.mean(e0):+.2f} %; target <= {100 * TARGET_NO_SHIFT:g} %)",
        f"  mean relative front error, release offset {RELEASE_OFFSET_T:g}: "
        f"{100 * np.mean(np.abs(e1)):.2f} % (signed {100 * np.mean(e1):+.2f} %; "
        f"target <= {100 * TARGET_OFFSET:g} %)",
    ]


def write_outputs(results: list[DamBreakResult], out: Path, stem: str = "dambreak"
                  ) -> list[Path]:
    """validation/dambreak.csv (every simulated curve and the experiment) and dambreak.png."""
    out.mkdir(parents=True, exist_ok=True)
    written = [out / f"{stem}.csv"]
    with open(written[0], "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["series", "dim", "resolution", "T", "Z", "Z_ritter"])
        for t, z in zip(EXPERIMENT_T, EXPERIMENT_Z):
            w.writerow(["experiment", "", "", t, z, f"{ritter_front(t):.6g}"])
        for r in results:
            for t, z in zip(r.T, r.Z):
                w.writerow(["simulation", r.setup.dim, r.setup.resolution, f"{t:.6g}", f"{z:.6g}",
                            f"{ritter_front(t):.6g}"])
    png = plot_fronts(results, out / f"{stem}.png")
    if png is not None:
        written.append(png)
    return written


def plot_fronts(results: list[DamBreakResult], path: Path) -> Path | None:
    """The simulated fronts against the experiment; None when matplotlib is not installed."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    fig, ax = plt.subplots(figsize=(6.4, 4.4), dpi=120)
    t_max = max([EXPERIMENT_T[-1]] + [float(r.T[-1]) for r in results])
    tt = np.linspace(0.0, t_max, 50)
    ax.plot(tt, ritter_front(tt), ":", color="grey", label="Ritter, Z = 1 + 2T")
    for r in results:
        walls = f" c_f={r.setup.wall_friction:g}" if r.setup.wall_friction is not None else ""
        label = (f"pbf {r.setup.dim}D a/{r.setup.resolution}{walls} "
                 f"({100 * r.mean_error():.1f} %, shifted {100 * r.mean_error(RELEASE_OFFSET_T):.1f} %)")
        ax.plot(r.T, r.Z, "-", label=label)
    ax.plot(EXPERIMENT_T, EXPERIMENT_Z, "ko", label="Martin & Moyce 1952, a = 2.25 in")
    ax.set_xlabel("T = t sqrt(2g/a)")
    ax.set_ylabel("Z = x_front / a")
    ax.set_xlim(0.0, t_max)
    ax.set_ylim(0.0, max(16.0, max(float(r.Z.max()) for r in results) if results else 16.0))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    ax.set_title("Dam break front (mean |relative error| in brackets)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def with_resolution(s: DamBreakSetup, resolution: int) -> DamBreakSetup:
    return replace(s, resolution=resolution)
