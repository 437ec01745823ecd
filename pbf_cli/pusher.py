"""The pusher's schedule: wall coordinate as a function of simulated time. Plain Python."""

from __future__ import annotations

import math

from .scene import Pusher, keyframe_segment, keyframe_speed


def wall_position(pusher: Pusher, t: float) -> float:
    """Wall coordinate [m] at time t [s]: keyframes interpolate linearly, or a sine about `rest`."""
    if pusher.oscillate is not None:
        o = pusher.oscillate
        return o.rest + o.amplitude * math.sin(2.0 * math.pi * t / o.period)
    xa, xb, f = keyframe_segment(pusher.keyframes, pusher.repeat, t)
    return xa + (xb - xa) * f


def extent(pusher: Pusher) -> tuple[float, float]:
    """The lowest and highest coordinate the wall reaches."""
    if pusher.oscillate is not None:
        o = pusher.oscillate
        return o.rest - o.amplitude, o.rest + o.amplitude
    coords = [x for _, x in pusher.keyframes]
    return min(coords), max(coords)


def max_speed(pusher: Pusher) -> float:
    """The fastest the wall moves [m/s]."""
    if pusher.oscillate is not None:
        o = pusher.oscillate
        return 2.0 * math.pi * o.amplitude / o.period
    return keyframe_speed(pusher.keyframes)
