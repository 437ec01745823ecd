"""Motion schedules: keyframes (linear between, held, looped) for the pusher and the obstacles,
and the pusher's wall coordinate as a function of simulated time. Plain Python."""

from __future__ import annotations

import bisect
import math

from .exact import sin_cos


def keyframe_speed(keys) -> float:
    """The fastest a keyframe schedule ((t, value), ...) moves [m/s]; values are coordinates or
    points."""
    def point(x):
        return x if isinstance(x, (tuple, list)) else (x,)

    return max((math.dist(point(xa), point(xb)) / (tb - ta)
                for (ta, xa), (tb, xb) in zip(keys, keys[1:]) if tb > ta), default=0.0)


def keyframe_segment(keys, repeat: bool, t: float):
    """(value before, value after, fraction between) of a keyframe schedule ((t, value), ...)
    at time t: linear between keys, held before the first and after the last, looped with
    `repeat`. The pusher's wall and a moving obstacle's translation both read it."""
    t0, t_end = keys[0][0], keys[-1][0]
    if repeat and t_end > t0 and t > t_end:
        t = t0 + math.fmod(t - t0, t_end - t0)
    if t <= t0:
        return keys[0][1], keys[0][1], 0.0
    if t >= t_end:
        return keys[-1][1], keys[-1][1], 0.0
    i = bisect.bisect_right([k[0] for k in keys], t)
    (ta, xa), (tb, xb) = keys[i - 1], keys[i]
    return xa, xb, (t - ta) / (tb - ta)



def wall_position(pusher, t: float) -> float:
    """Wall coordinate [m] at time t [s]: keyframes interpolate linearly, or a sine about `rest`."""
    if pusher.oscillate is not None:
        o = pusher.oscillate
        return o.rest + o.amplitude * sin_cos(2.0 * math.pi * t / o.period)[0]
    xa, xb, f = keyframe_segment(pusher.keyframes, pusher.repeat, t)
    return xa + (xb - xa) * f


def extent(pusher) -> tuple[float, float]:
    """The lowest and highest coordinate the wall reaches."""
    if pusher.oscillate is not None:
        o = pusher.oscillate
        return o.rest - o.amplitude, o.rest + o.amplitude
    coords = [x for _, x in pusher.keyframes]
    return min(coords), max(coords)


def max_speed(pusher) -> float:
    """The fastest the wall moves [m/s]."""
    if pusher.oscillate is not None:
        o = pusher.oscillate
        return 2.0 * math.pi * o.amplitude / o.period
    return keyframe_speed(pusher.keyframes)
