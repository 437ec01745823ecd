"""Per-frame measures of error and motion, from a state in NumPy (deterministic, order-fixed)."""

from __future__ import annotations

import numpy as np


def frame_metrics(state: dict[str, np.ndarray], model, rest_density: float, dt: float,
                  substeps: int, iterations: float, solver_error: float) -> dict[str, float]:
    ratio = state["density_ratio"].astype(np.float64)
    if len(ratio) == 0:  # an emitter's scene before its first layer
        ratio = np.ones(1)
    v = state["velocities"].astype(np.float64)
    speed_sq = (v * v).sum(axis=1)
    max_speed = float(np.sqrt(speed_sq.max(initial=0.0)))
    mass = rest_density * model.rest_volume  # kg per particle (m^dim scaled: kg/m in 2D)
    return {
        "mean_density_ratio": float(ratio.mean()),
        "max_density_ratio": float(ratio.max()),
        "mean_compression": float(np.maximum(ratio - 1.0, 0.0).mean()),
        "max_compression": float(max(ratio.max() - 1.0, 0.0)),
        "solver_error": float(solver_error),
        "iterations": float(iterations),
        "substeps": int(substeps),
        "max_speed": max_speed,
        "cfl": float(max_speed * dt / model.spacing),
        "kinetic_energy": float(0.5 * mass * speed_sq.sum()),
    }

