"""Water that comes and goes: the `[[emitter]]` and `[[sink]]` tables as frozen dataclasses.

An emitter is a flat surface (3D: a rectangle or a disk; 2D: a segment) that fluid enters
through along its normal at `speed`; a sink is a box or a sphere (2D: box or circle) that
removes every particle whose centre enters it. `domain.open` (schema.Domain) names the faces
of the tank that fluid leaves through. Parsed by parse_flow.py; no Taichi, no NumPy here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..geometry.motion import keyframe_segment

EMITTER_KINDS = {2: ("segment",), 3: ("rectangle", "disk")}
SINK_KINDS = {2: ("box", "circle"), 3: ("box", "sphere")}
WHEN_FULL = ("stop", "stop_emitting")  # fluid.when_full: what a run does at fluid.max_particles


@dataclass(frozen=True)
class Emitter:
    """Fluid enters through this surface at `speed` [m/s] along `normal` between `start` and
    `stop` [s] (or until `count` particles are in). The surface's axes: u is the world axis
    least aligned with the normal (the first such), made perpendicular to it; v = n x u (3D).
    A rectangle's `size` is (along u, along v) [m]; a segment's (its length along u,) [m]."""

    name: str
    kind: str  # "rectangle", "disk" (3D) or "segment" (2D)
    centre: tuple[float, ...]  # [m], at t = 0 (or keyframe 0)
    normal: tuple[float, ...]  # unit, the direction the fluid leaves in
    size: tuple[float, ...] = ()  # rectangle (a, b) / segment (length,) [m]
    radius: float = 0.0  # disk [m]
    # ((t s, speed m/s), ...): linear between, held before the first and after the last;
    # a constant speed is ((0, speed),)
    speed: tuple[tuple[float, float], ...] = ((0.0, 1.0),)
    start: float = 0.0  # [s]
    stop: float | None = None  # [s]; None = until the end of the scene
    count: int | None = None  # particles after which it stops; None = no limit
    keyframes: tuple[tuple[float, tuple[float, ...]], ...] = ()  # ((t s, centre m), ...)
    repeat: bool = False  # loop the centre's keyframes

    @property
    def area(self) -> float:
        """The nominal area [m^2] (2D: the segment's length [m])."""
        if self.kind == "disk":
            return math.pi * self.radius ** 2
        return math.prod(self.size)

    def speed_at(self, t: float) -> float:
        """[m/s] at time t: 0 outside start..stop, else the speed schedule."""
        if t < self.start or (self.stop is not None and t >= self.stop):
            return 0.0
        return self.schedule(t)

    def schedule(self, t: float) -> float:
        """The speed keyframes at t [m/s], start and stop aside."""
        a, b, f = keyframe_segment(self.speed, False, t)
        return a + (b - a) * f

    def centre_at(self, t: float) -> tuple[float, ...]:
        if not self.keyframes:
            return self.centre
        a, b, f = keyframe_segment(self.keyframes, self.repeat, t)
        return tuple(x + (y - x) * f for x, y in zip(a, b))

    @property
    def max_speed(self) -> float:
        return max(v for _, v in self.speed)


@dataclass(frozen=True)
class Sink:
    """Removes every particle whose centre is inside: a box (min, max) or a sphere / circle
    (centre, radius)."""

    name: str
    kind: str  # "box", "sphere" or "circle"
    box_min: tuple[float, ...] = ()
    box_max: tuple[float, ...] = ()
    centre: tuple[float, ...] = ()
    radius: float = 0.0

    @property
    def volume(self) -> float:
        if self.kind == "box":
            return math.prod(b - a for a, b in zip(self.box_min, self.box_max))
        dim = len(self.centre)
        return math.pi * self.radius ** 2 if dim == 2 else 4.0 / 3.0 * math.pi * self.radius ** 3
