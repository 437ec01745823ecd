"""`pbf plot`: a run's per-frame metrics from its manifest against simulated time, one PNG.

matplotlib is imported inside `plot_run` only (the `plot` extra).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .run_folder import LookError, Run

# (panel title, [(manifest key, legend label, scale)], y label)
PANELS = (
    ("compression", [("mean_compression", "mean", 100.0), ("max_compression", "max", 100.0)],
     "ρ/ρ₀ − 1 [%]"),
    ("solver error", [("solver_error", "last iteration, mean", 100.0)], "[%]"),
    ("iterations", [("iterations", "per substep, mean", 1.0)], ""),
    ("substeps", [("substeps", "per frame", 1.0)], ""),
    ("CFL number", [("cfl", "max speed × dt / spacing", 1.0)], ""),
    ("max speed", [("max_speed", "", 1.0)], "[m/s]"),
    ("kinetic energy", [("kinetic_energy", "", 1.0)], "[J]"),
    ("wall time", [("wall_seconds", "per frame", 1.0)], "[s]"),
)


def series(run: Run, key: str) -> tuple[np.ndarray, np.ndarray]:
    """(time, value) of a metric over the frames that measured it: frame 0, the initial state,
    has no step and so no substeps, iterations or solver error."""
    t, y = [], []
    for e in run.entries:
        v = e.get(key)
        if not isinstance(v, (int, float)):
            continue
        if key in ("solver_error", "iterations", "substeps", "cfl", "wall_seconds") \
                and not e.get("substeps"):
            continue
        t.append(float(e.get("time", 0.0)))
        y.append(float(v))
    return np.asarray(t), np.asarray(y)


def plot_run(run: Run, path: Path, size: tuple[int, int] = (1600, 900)) -> Path:
    if not run.entries:
        raise LookError(f"{run.directory}: the manifest lists no frame yet")
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from ..io.ply import write_atomic

    w, h = size
    fig = Figure(figsize=(w / 100, h / 100), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 4, sharex=True).ravel()
    name = (run.scene.get("scene") or {}).get("name", run.directory.name)
    fig.suptitle(f"{name}: {run.manifest.get('particles', '?'):,} particles, "
                 f"{len(run.entries)} frames — {run.directory}", fontsize=11)
    for ax, (title, keys, unit) in zip(axes, PANELS):
        for key, label, scale in keys:
            t, y = series(run, key)
            if len(t):
                ax.plot(t, y * scale, ".-", ms=3, lw=1, label=label or None)
        ax.set_title(title, fontsize=10)
        ax.set_ylabel(unit, fontsize=9)
        ax.tick_params(labelsize=8)
        ax.grid(alpha=0.3)
        if any(label for _, label, _ in keys):
            ax.legend(fontsize=8, loc="best")
    for ax in axes[4:]:
        ax.set_xlabel("simulated time [s]", fontsize=9)
    write_atomic(path, lambda f: fig.savefig(f, format="png"))
    return path
