"""An emitter's surface on the particle lattice: its axes, the points of one layer, and how
many particles its schedule can put in. NumPy only; the emitter comes in as a plain object
(scene/inflow.py's Emitter). Only +, -, *, / and sqrt feed the points (the same bits on every
CPU: docs/portability.md)."""

from __future__ import annotations

import math

import numpy as np


def surface_axes(normal) -> tuple[np.ndarray, ...]:
    """(u,) in 2D, (u, v) in 3D: u is the world axis least aligned with the normal (the first
    such) made perpendicular to it, v = n x u. An axis-aligned normal gets world axes."""
    n = np.asarray(normal, dtype=np.float64)
    dim = len(n)
    k = int(np.argmin(np.abs(n)))
    e = np.zeros(dim)
    e[k] = 1.0
    u = e - n[k] * n
    u /= math.sqrt(float(u @ u))
    if dim == 2:
        return (u,)
    v = np.array([n[1] * u[2] - n[2] * u[1], n[2] * u[0] - n[0] * u[2],
                  n[0] * u[1] - n[1] * u[0]])
    return u, v


def layer_offsets(emitter, spacing: float) -> np.ndarray:
    """One layer's points relative to the centre (P, dim), on a square lattice of `spacing`
    centred on the centre: round(side / spacing) points per side of a rectangle or segment, the
    lattice points inside a disk's radius."""
    axes = surface_axes(emitter.normal)
    d = spacing
    if emitter.kind == "disk":
        k = int(math.ceil(emitter.radius / d))
        # the lattice is offset half a spacing where that fits more of the disk's area
        best = None
        for shift in (0.0, 0.5):
            g = (np.arange(-k - 1, k + 2) + shift) * d
            a, b = np.meshgrid(g, g, indexing="ij")
            keep = a * a + b * b <= emitter.radius ** 2
            if best is None or keep.sum() > best[0].sum():
                best = (keep, a, b)
        keep, a, b = best
        coords = [a[keep], b[keep]]
    else:
        counts = [max(int(round(s / d)), 1) for s in emitter.size]
        lines = [(np.arange(c) - 0.5 * (c - 1)) * d for c in counts]
        grids = np.meshgrid(*lines, indexing="ij")
        coords = [g.ravel() for g in grids]
    out = np.zeros((len(coords[0]), len(emitter.normal)))
    for c, axis in zip(coords, axes):
        out += c[:, None] * axis[None, :]
    return out


def footprint(emitter, spacing: float) -> tuple[float, ...]:
    """The half sizes along (u, v) (rectangle, segment) or the radius (disk) of the surface
    the emitted points cover: half a spacing past the outermost points."""
    if emitter.kind == "disk":
        return (emitter.radius,)
    return tuple(0.5 * max(int(round(s / spacing)), 1) * spacing for s in emitter.size)


def emitted_distance(emitter, t0: float, t1: float) -> float:
    """The length of fluid [m] the schedule pushes through the surface between t0 and t1
    (the speed keyframes are linear: the trapezoid rule on their knots is exact)."""
    lo = max(t0, emitter.start)
    hi = t1 if emitter.stop is None else min(t1, emitter.stop)
    if not hi > lo:
        return 0.0
    knots = sorted({lo, hi, *[t for t, _ in emitter.speed if lo < t < hi]})
    total = 0.0
    for a, b in zip(knots, knots[1:]):
        total += 0.5 * (emitter.schedule(a) + emitter.schedule(b)) * (b - a)
    return total


def planned_count(emitter, spacing: float, duration: float, pitch: float = 1.0) -> int:
    """The most particles the emitter can put in over [0, duration]: a layer each time the
    fluid has moved `pitch` spacings on, capped by its `count`."""
    per_layer = len(layer_offsets(emitter, spacing))
    distance = emitted_distance(emitter, 0.0, duration)
    if emitter.start > duration or distance <= 0.0:
        return 0
    layers = int(math.floor(distance / (pitch * spacing) + 1e-9))
    total = layers * per_layer
    return min(total, emitter.count) if emitter.count is not None else total
