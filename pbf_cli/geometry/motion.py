"""Motion schedules: keyframes (linear between, held, looped) for the pusher and the obstacles,
the pusher's wall coordinate as a function of simulated time, and the rotations of turning
obstacles (unit quaternions (w, x, y, z), slerp between keyframes). Plain Python."""

from __future__ import annotations

import bisect
import math

from .exact import acos, sin_cos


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


# --------------------------------------------------------------------------- rotations
def quat_mul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def quat_conj(q):
    return (q[0], -q[1], -q[2], -q[3])


def quat_axis_angle(axis, angle: float):
    """The rotation by `angle` [rad] about `axis` (any length > 0)."""
    n = math.sqrt(sum(a * a for a in axis))
    sin, cos = sin_cos(0.5 * angle)
    s = sin / n
    return (cos, axis[0] * s, axis[1] * s, axis[2] * s)


def quat_from_euler(degrees):
    """`rotate`'s convention: degrees about x, then y, then z (R = Rz Ry Rx)."""
    q = (1.0, 0.0, 0.0, 0.0)
    for a, deg in enumerate(degrees):
        axis = [0.0, 0.0, 0.0]
        axis[a] = 1.0
        q = quat_mul(quat_axis_angle(axis, math.radians(deg)), q)
    return q


def euler_from_quat(q):
    """Degrees about x, then y, then z (R = Rz Ry Rx) of a unit quaternion: what a Transform
    SOP with rotate order x y z takes. For the manifest only (the library's asin and atan2: no
    frame depends on these bits)."""
    m = quat_matrix(q)
    sy = max(-1.0, min(1.0, -m[2][0]))
    y = math.asin(sy)
    if abs(sy) < 1.0 - 1e-12:
        x, z = math.atan2(m[2][1], m[2][2]), math.atan2(m[1][0], m[0][0])
    else:  # gimbal lock: all of the turn about z
        x, z = 0.0, math.atan2(-m[0][1], m[1][1])
    return tuple(math.degrees(a) for a in (x, y, z))


def quat_matrix(q):
    """The 3 x 3 rotation matrix (rows) of a unit quaternion."""
    w, x, y, z = q
    return ((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
            (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
            (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))


def quat_angle(a, b) -> float:
    """The angle [rad] of the rotation from a to b (the shorter way)."""
    d = abs(sum(x * y for x, y in zip(a, b)))
    return 2.0 * acos(min(d, 1.0))


def slerp(a, b, f: float):
    """The rotation a fraction f of the way from a to b along the shorter arc."""
    d = sum(x * y for x, y in zip(a, b))
    if d < 0.0:
        b, d = tuple(-x for x in b), -d
    if d > 1.0 - 1e-12:
        out = tuple(x + (y - x) * f for x, y in zip(a, b))
    else:
        theta = acos(d)
        wa, wb = sin_cos((1.0 - f) * theta)[0], sin_cos(f * theta)[0]
        out = tuple((wa * x + wb * y) for x, y in zip(a, b))
    n = math.sqrt(sum(x * x for x in out))
    return tuple(x / n for x in out)


def obstacle_turn(o, t: float):
    """An obstacle's rotation from t = 0 to t (unit quaternion; 2D: about z): its angular
    velocity times t, or its keyframes' rotations (2D: the angle linear between keys; 3D: slerp
    between the keys' rotations, each segment the shorter way)."""
    if not o.turning:
        return (1.0, 0.0, 0.0, 0.0)
    plane = len(o.shape.rotate) == 1
    if o.angular_velocity:
        w = o.angular_velocity
        if plane:
            return quat_axis_angle((0.0, 0.0, 1.0), w[0] * t)
        return quat_axis_angle(w, math.sqrt(sum(a * a for a in w)) * t)
    if plane:
        keys = tuple((k[0], k[2][0]) for k in o.keyframes)
        a, b, f = keyframe_segment(keys, o.repeat, t)
        return quat_axis_angle((0.0, 0.0, 1.0), math.radians(a + (b - a) * f - keys[0][1]))
    keys = tuple((k[0], quat_from_euler(k[2])) for k in o.keyframes)
    a, b, f = keyframe_segment(keys, o.repeat, t)
    return quat_mul(slerp(a, b, f), quat_conj(keys[0][1]))


def obstacle_pose(o, t: float):
    """(R, T) with the obstacle at time t = R x + T of itself at t = 0 (R's rows, dim x dim):
    turned about the pivot (which moves with the translation) or about its own origin."""
    dim = len(o.shape.translate)
    r = tuple(row[:dim] for row in quat_matrix(obstacle_turn(o, t))[:dim])
    t0, t1 = o.translation(0.0), o.translation(t)
    if o.angular_velocity:
        c = tuple(p + b - a for p, a, b in zip(o.pivot, t0, t1))
        return r, tuple(c[i] - sum(r[i][j] * o.pivot[j] for j in range(dim)) for i in range(dim))
    return r, tuple(t1[i] - sum(r[i][j] * t0[j] for j in range(dim)) for i in range(dim))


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
