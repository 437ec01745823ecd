"""`pbf bench`: speed against error.

Three sections, all printed as tables and written as CSV into the output folder:

- headline: wall seconds per simulated second of dam_break_3d from 0 to 1 s in the default
  error-target mode (0.1 % mean compression, CFL stepping; at least 4 substeps per frame:
  dt <= 5 ms), with the substeps and iterations used and the mean and max compression over the
  frames (issue 12); beside it the default of two releases ago (plain Jacobi, CFL 0.4).
- scenes: the bundled benchmark scenes (configs/dam_break_3d.toml, configs/paper_2d.toml) for a
  fixed number of substeps after one warm-up frame (which compiles the kernels): ms per substep,
  particle-iterations per second, mean and max compression at the end.
- sweep: the knobs that trade speed for accuracy (fixed iterations or the error target, substeps
  through the dimensionless time step, the kernel radius) on a small Martin & Moyce dam break:
  wall ms per simulated second, particle-iterations per second, mean/max compression, and the
  front-position error against the experiment. With matplotlib, a plot of time against error
  (the Pareto front) goes next to the CSV.

Timings leave out the first stepped frame (kernel compilation). They are wall-clock times on a
shared machine: compare rows of one run, not runs of different days.
"""

from __future__ import annotations

import csv
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np

from ..scene.bundled import resolve_scene
from .validation import RELEASE_OFFSET_T, DamBreakSetup, run_dambreak

DEFAULT_SCENES = ("dam_break_3d", "paper_2d")  # bundled scene names (pbf scenes)
HEADLINE_SCENE = "dam_break_3d"
# The headline's first row runs the scene in the product's error-target mode
# (Solver.as_error_target: what a scene with no [solver] keys gets), at least 4 substeps per frame
# (dt <= 5 ms at 50 fps); the second, these keys over it: the error target as it ran by default
# two releases ago (plain Jacobi at relaxation 1, no peak bound, CFL 0.4, every denominator
# recomputed, no coarse step).
PREVIOUS_DEFAULT = {"relaxation": 1.0, "chebyshev_rho": None, "max_peak_error": None,
                    "min_iterations": 2, "cfl": 0.4, "reuse_denominators": False,
                    "coarse_correction": False}


# --------------------------------------------------------------------------- the headline


def headline_scene(path: str | Path, **overrides):
    """The scene with the headline settings (and `overrides`) in its solver; no guard: measure."""
    from ..scene.parse import load_scene

    scene = load_scene(path)
    # (a changing count runs without the coarse grid, as obstacles do)
    default = scene.solver.as_error_target(scene.dim, bool(scene.obstacles) or scene.has_flow)
    return replace(scene, solver=replace(default, guard=False, substeps=4, **overrides))


def bench_headline(path: str | Path, seconds: float = 1.0,
                   echo: Callable[[str], None] | None = None, **overrides) -> dict:
    """Wall time per simulated second from 0 to `seconds`, leaving out the first frame (it
    compiles the kernels), with what the error target and CFL stepping used."""
    from ..sim.runner import Simulation

    scene = headline_scene(path, **overrides)
    sim = Simulation(scene)
    frames = max(int(round(seconds * scene.scene.fps)), 2)
    sim.advance_frame()
    substeps, iterations, mean_c, max_c, wall = [], 0.0, [], [], 0.0
    for _ in range(1, frames):
        t0 = time.perf_counter()
        step = sim.advance_frame()
        state = sim.state()
        wall += time.perf_counter() - t0
        stats = sim.frame_stats(state, step)
        substeps.append(step.substeps)
        iterations += step.iterations * step.substeps
        mean_c.append(stats["mean_compression"])
        max_c.append(stats["max_compression"])
        if echo is not None and (sim.frame % 10 == 0 or sim.frame == frames):
            echo(f"  frame {sim.frame}/{frames}: {wall:.1f} s wall, {step.substeps} substeps, "
                 f"{step.iterations:.2f} iterations per substep")
    simulated = (frames - 1) * sim.frame_dt
    return {
        "scene": str(path),
        "settings": ",".join(f"{k}={'off' if v is None or v is False else f'{v:g}'}"
                             for k, v in overrides.items()) or "default",
        "particles": sim.n,
        "simulated_s": simulated,
        "wall_s_per_simulated_s": wall / simulated,
        "substeps_per_frame": float(np.mean(substeps)),
        "iterations_per_substep": iterations / sum(substeps),
        "mean_compression": float(np.mean(mean_c)),
        "max_compression": float(np.max(max_c)),
    }


HEADLINE_COLUMNS = (("scene", "{}"), ("settings", "{}"), ("particles", "{:d}"), ("simulated_s", "{:.2f}"),
                    ("wall_s_per_simulated_s", "{:.2f}"), ("substeps_per_frame", "{:.1f}"),
                    ("iterations_per_substep", "{:.2f}"), ("mean_compression", "{:.3%}"),
                    ("max_compression", "{:.2%}"))


# --------------------------------------------------------------------------- the scenes


def bench_scene(path: str | Path, substeps: int = 20) -> dict:
    """Time `substeps` substeps (whole frames, at least one) of a scene after a warm-up frame."""
    import taichi as ti

    from ..scene.parse import load_scene
    from ..sim.runner import Simulation

    scene = load_scene(path)
    sim = Simulation(scene)
    sim.advance_frame()  # warm-up: compiles every kernel the scene uses
    ti.sync()
    done, iterations, solver_errors = 0, 0.0, []
    t0 = time.perf_counter()
    while done < substeps:
        step = sim.advance_frame()
        done += step.substeps
        iterations += step.iterations * step.substeps
        solver_errors.append(step.error)
    ti.sync()
    wall = time.perf_counter() - t0
    stats = sim.frame_stats(sim.state(), step)
    return {
        "scene": str(path),
        "dim": scene.dim,
        "particles": sim.n,
        "substeps": done,
        "iterations_per_substep": iterations / done,
        "ms_per_substep": 1e3 * wall / done,
        "particle_iterations_per_s": sim.n * iterations / wall,
        "mean_compression": stats["mean_compression"],
        "max_compression": stats["max_compression"],
        # The solver's own error (mean compression at its last lambda pass), averaged over the
        # timed frames: the "mean solver density error" other PBF codes report.
        "mean_solver_error": float(np.mean(solver_errors)),
        "simulated_time": sim.time,
    }


SCENE_COLUMNS = (("scene", "{}"), ("particles", "{:d}"), ("substeps", "{:d}"),
                 ("iterations_per_substep", "{:.2f}"), ("ms_per_substep", "{:.2f}"),
                 ("particle_iterations_per_s", "{:.3g}"), ("mean_compression", "{:.4%}"),
                 ("max_compression", "{:.3%}"), ("mean_solver_error", "{:.4%}"))


# --------------------------------------------------------------------------- the sweep


@dataclass(frozen=True)
class BenchConfig:
    label: str
    knob: str  # which knob the row varies
    setup: DamBreakSetup


def sweep_configs(dim: int = 2, resolution: int = 16) -> list[BenchConfig]:
    """The default sweep: one knob at a time around the baseline, the default error-target
    mode (error target 0.1 %, CFL 1); the fixed-iteration rows keep the baseline's dt."""
    base = DamBreakSetup(dim=dim, resolution=resolution)
    fixed = replace(base, max_density_error=None)
    rows = [BenchConfig(f"baseline err=1e-3 cfl={base.cfl:g} h=2d", "baseline", base)]
    rows += [BenchConfig(f"iterations={n}", "iterations", replace(fixed, iterations=n))
             for n in (2, 4, 8)]
    rows += [BenchConfig(f"err={e:g}", "error target", replace(base, max_density_error=e))
             for e in (1e-2, 3e-3, 3e-4)]
    rows += [BenchConfig(f"cfl={c:g}", "substeps", replace(base, cfl=c)) for c in (2.0, 0.4)]
    rows += [BenchConfig(f"h={k:g}d", "kernel radius", replace(base, kernel_ratio=k))
             for k in (1.5, 2.5)]
    rows.append(BenchConfig("poly6_spiky", "kernel", replace(base, kernel="poly6_spiky")))
    return rows


def bench_config(c: BenchConfig) -> dict:
    r = run_dambreak(c.setup)
    s = c.setup
    steady = max(r.steady_wall_seconds, 1e-9)
    return {
        "label": c.label,
        "knob": c.knob,
        "dim": s.dim,
        "resolution": s.resolution,
        "particles": r.particles,
        "substeps_per_frame": s.substeps_per_frame(),
        "dt_ms": 1e3 * s.frame_T * s.time_unit / s.substeps_per_frame(),
        "iterations_per_substep": r.iterations / max(r.substeps, 1),
        "wall_s": r.wall_seconds,
        "ms_per_simulated_s": 1e3 * steady / max(r.steady_simulated_seconds, 1e-12),
        "particle_iterations_per_s": r.particles * r.steady_iterations / steady,
        "mean_compression": r.mean_compression,
        "max_compression": r.max_compression,
        "front_error": r.mean_error(0.0),
        "front_error_offset": r.mean_error(RELEASE_OFFSET_T),
    }


SWEEP_COLUMNS = (("label", "{}"), ("particles", "{:d}"), ("substeps_per_frame", "{:d}"),
                 ("iterations_per_substep", "{:.2f}"), ("ms_per_simulated_s", "{:.0f}"),
                 ("particle_iterations_per_s", "{:.3g}"), ("mean_compression", "{:.3%}"),
                 ("max_compression", "{:.2%}"), ("front_error", "{:.2%}"),
                 ("front_error_offset", "{:.2%}"))


# --------------------------------------------------------------------------- output


def format_table(rows: list[dict], columns) -> list[str]:
    cells = [[name for name, _ in columns]]
    for r in rows:
        cells.append([fmt.format(r[name]) for name, fmt in columns])
    widths = [max(len(row[k]) for row in cells) for k in range(len(columns))]
    lines = []
    for n, row in enumerate(cells):
        lines.append("  ".join(c.ljust(w) if k == 0 else c.rjust(w)
                               for k, (c, w) in enumerate(zip(row, widths))))
        if n == 0:
            lines.append("  ".join("-" * w for w in widths))
    return lines


def write_csv(rows: list[dict], path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    return path


def pareto(points: list[tuple[float, float]]) -> list[int]:
    """Indices of the points no other point beats on both coordinates (lower is better)."""
    keep = []
    for i, (x, y) in enumerate(points):
        if not any((xo <= x and yo <= y) and (xo < x or yo < y) for xo, yo in points):
            keep.append(i)
    return sorted(keep, key=lambda i: points[i][0])


def plot_pareto(rows: list[dict], path: Path) -> Path | None:
    """Time against error, one panel per error measure; None when matplotlib is missing."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        import matplotlib.ticker
    except ImportError:
        return None
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.4), dpi=120)
    for ax, key, title in ((axes[0], "mean_compression", "mean compression (numerical error)"),
                           (axes[1], "front_error", "front error vs Martin & Moyce")):
        xs = [max(100 * r[key], 1e-4) for r in rows]
        ys = [r["ms_per_simulated_s"] for r in rows]
        for knob in dict.fromkeys(r["knob"] for r in rows):
            idx = [i for i, r in enumerate(rows) if r["knob"] == knob]
            ax.scatter([xs[i] for i in idx], [ys[i] for i in idx], label=knob, zorder=3)
        for i, r in enumerate(rows):
            ax.annotate(r["label"].split(" ")[0], (xs[i], ys[i]), fontsize=7,
                        xytext=(3, 3), textcoords="offset points")
        front = pareto(list(zip(xs, ys)))
        ax.plot([xs[i] for i in front], [ys[i] for i in front], "k--", lw=1, label="Pareto front")
        ax.set_xscale("log")
        ax.set_yscale("log")
        for axis in (ax.xaxis, ax.yaxis):
            axis.set_major_locator(matplotlib.ticker.LogLocator(subs=(1.0, 2.0, 5.0)))
            axis.set_major_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
            axis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_xlabel(f"{title} [%]")
        ax.set_ylabel("wall ms per simulated second")
        ax.grid(alpha=0.3, which="both")
    axes[0].legend(fontsize=7)
    r0 = rows[0]
    fig.suptitle(f"Speed against error: {r0['dim']}D dam break, {r0['particles']} particles "
                 f"(spacing a/{r0['resolution']})", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------- the command


def run_bench(out: Path, scenes: list[str] | None, substeps: int, configs: list[BenchConfig] | None,
              echo: Callable[[str], None] = print, headline: str | None = None,
              headline_seconds: float = 1.0) -> dict[str, list[dict]]:
    """Runs the sections asked for (None = skip), printing tables as they complete."""
    out.mkdir(parents=True, exist_ok=True)
    results: dict[str, list[dict]] = {}
    if headline:
        from ..scene.schema import Solver

        echo(f"headline: {headline} from 0 to {headline_seconds:g} s in the default error-target "
             f"mode ({Solver().mode()}), >= 4 substeps per frame; then the previous default")
        rows = [bench_headline(Path(resolve_scene(headline)), headline_seconds, echo, **o)
                for o in ({}, PREVIOUS_DEFAULT)]
        for r in rows:
            r["scene"] = headline
        for line in format_table(rows, HEADLINE_COLUMNS):
            echo(line)
        echo(f"wrote {write_csv(rows, out / 'headline.csv')}")
        results["headline"] = rows
    if scenes:
        echo(f"scenes: {substeps} substeps each after a warm-up frame")
        rows = []
        for path in scenes:
            p = Path(resolve_scene(str(path)))
            rows.append(bench_scene(p, substeps))
            rows[-1]["scene"] = str(path)
            echo(f"  {path}: {rows[-1]['ms_per_substep']:.2f} ms/substep")
        for line in format_table(rows, SCENE_COLUMNS):
            echo(line)
        echo(f"wrote {write_csv(rows, out / 'scenes.csv')}")
        results["scenes"] = rows
    if configs:
        s0 = configs[0].setup
        echo(f"sweep: Martin & Moyce dam break, {s0.dim}D, spacing a/{s0.resolution}, "
             f"to T = {s0.t_end:g}; {len(configs)} configurations")
        rows = []
        for c in configs:
            rows.append(bench_config(c))
            echo(f"  {c.label}: {rows[-1]['ms_per_simulated_s']:.0f} ms per simulated s, "
                 f"mean compression {rows[-1]['mean_compression']:.3%}, "
                 f"front error {rows[-1]['front_error']:.2%}")
        for line in format_table(rows, SWEEP_COLUMNS):
            echo(line)
        echo(f"wrote {write_csv(rows, out / 'bench.csv')}")
        png = plot_pareto(rows, out / "pareto.png")
        echo(f"wrote {png}" if png else "matplotlib not installed: no plot "
                                        "(pip install 'pbf[plot]')")
        results["sweep"] = rows
    return results


def select_configs(configs: list[BenchConfig], only: str | None) -> list[BenchConfig]:
    """Keeps the configurations whose label or knob starts with one of the comma-separated names."""
    if not only:
        return configs
    names = [n.strip() for n in only.split(",") if n.strip()]
    chosen = [c for c in configs if any(c.label.startswith(n) or c.knob == n for n in names)]
    if not chosen:
        raise ValueError(f"--only {only!r} matches none of: "
                         + ", ".join(c.label.split(" ")[0] for c in configs))
    return chosen
