"""The stability guard: bounds a healthy frame never leaves, checked before a frame is written.

A run is accurate or loudly stopped. In error-target mode a frame that misses its target is redone
with more substeps (runner.py); in every mode, a frame whose measured state leaves these bounds
stops the run (exit 1) before the frame is written. The bounds were chosen from measurements
(docs/solver.md, "The stability guard"; margins in docs/validation.md): every bundled scene and
validation case stays far inside them, and a boiling tank (fixed 4 substeps x 4 iterations, 20 layers deep) leaves them within a few
frames. No Taichi here: the guard reads the per-frame metrics (metrics.py) in NumPy.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

# Measured on healthy runs (docs/validation.md, "Guard margins"): mean compression <= 0.3 %,
# max <= 8 %, CFL <= 0.75, energy gain <= 0.01 of the energy scale. The boiling tank: max compression 80-100 %, CFL 3-10.
MAX_MEAN_COMPRESSION = 0.05
MAX_MAX_COMPRESSION = 0.5
MAX_CFL = 2.5
MAX_ENERGY_GAIN = 0.1


@dataclass(frozen=True)
class Bounds:
    mean_compression: float = MAX_MEAN_COMPRESSION  # mean of max(rho/rho0 - 1, 0)
    max_compression: float = MAX_MAX_COMPRESSION  # max rho/rho0 - 1
    cfl: float = MAX_CFL  # max speed x substep / spacing
    # Gain of kinetic + potential energy since the run's start, as a fraction of the energy
    # scale M |g| H (H: the domain's extent along gravity), plus what a moving wall or obstacle
    # can put in.
    energy_gain: float = MAX_ENERGY_GAIN

    @classmethod
    def for_cfl(cls, cfl: float | None) -> "Bounds":
        """The bounds of a run stepped at CFL number `cfl` (None: fixed substeps): the CFL bound
        is MAX_CFL times the step's own CFL where that is above 1, so that it stops what grew
        2.5x past the step it was sized for, whatever the step (healthy frames measure up to
        1.17x their CFL: speed grows within a substep)."""
        return cls(cfl=MAX_CFL * max(1.0, cfl or 0.0))

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


class Energy:
    """Mechanical energy of a state: PBF dissipates it; only a pusher can add to it."""

    def __init__(self, mass: float, gravity, domain_min, domain_max, n: int,
                 pusher_speed: float = 0.0):
        g = np.asarray(gravity, dtype=np.float64)
        self.mass = float(mass)
        self.gravity = g
        g_norm = float(np.linalg.norm(g))
        extent = np.asarray(domain_max, float) - np.asarray(domain_min, float)
        height = float(np.abs(extent @ g) / g_norm) if g_norm > 0 else float(extent.max())
        # M |g| H, or M (1 m/s)^2 without gravity: the scale the gain is measured against.
        self.scale = self.mass * n * max(g_norm * height, 1.0)
        # A wall or obstacle moving at u can throw fluid at 2u and lift it the whole domain.
        self.pusher_allowance = (self.mass * n * (2.0 * pusher_speed ** 2 + g_norm * height)
                                 if pusher_speed > 0 else 0.0)

    def __call__(self, state: dict[str, np.ndarray]) -> float:
        x = state["positions"].astype(np.float64)
        v = state["velocities"].astype(np.float64)
        kinetic = 0.5 * self.mass * float((v * v).sum())
        potential = -self.mass * float((x @ self.gravity).sum())
        return kinetic + potential

    def gain(self, energy: float, start: float) -> float:
        """Energy gained since the start beyond what a pusher may add, over the energy scale."""
        return (energy - start - self.pusher_allowance) / self.scale


def violation(stats: dict[str, float], energy_gain: float, bounds: Bounds) -> str | None:
    """The first bound a frame breaks, as words for the error line; None if it is healthy."""
    checks = (
        ("max compression", stats["max_compression"], bounds.max_compression, True),
        ("mean compression", stats["mean_compression"], bounds.mean_compression, True),
        ("CFL number", stats["cfl"], bounds.cfl, False),
        ("energy gain", energy_gain, bounds.energy_gain, False),
    )
    for name, value, bound, percent in checks:
        if not value <= bound:  # NaN breaks every bound
            shown = (f"{100 * value:.3g} % > {100 * bound:g} %" if percent
                     else f"{value:.3g} > {bound:g}")
            return f"{name} {shown}"
    return None
