"""The pusher's schedule: wall coordinate as a function of simulated time. Plain Python."""

from __future__ import annotations

import bisect
import math

from .scene import Pusher


def wall_position(pusher: Pusher, t: float) -> float:
    """Wall coordinate [m] at time t [s]: keyframes interpolate linearly, or a sine about `rest`."""
    if pusher.oscillate is not None:
        o = pusher.oscillate
        return o.rest + o.amplitude * math.sin(2.0 * math.pi * t / o.period)
    keys = pusher.keyframes
    t0, t_end = keys[0][0], keys[-1][0]
    if pusher.repeat and t_end > t0 and t > t_end:
        t = t0 + math.fmod(t - t0, t_end - t0)
    if t <= t0:
        return keys[0][1]
    if t >= t_end:
        return keys[-1][1]
    times = [k[0] for k in keys]
    i = bisect.bisect_right(times, t)
    (ta, xa), (tb, xb) = keys[i - 1], keys[i]
    return xa + (xb - xa) * (t - ta) / (tb - ta)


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
    keys = pusher.keyframes
    return max((abs(xb - xa) / (tb - ta) for (ta, xa), (tb, xb) in zip(keys, keys[1:])
                if tb > ta), default=0.0)
