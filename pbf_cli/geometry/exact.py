"""Host-side maths whose bits do not depend on the CPU (issue 23, docs/portability.md).

Measured under QEMU (`-cpu Nehalem` against `-cpu Haswell` and an AMD EPYC): NumPy's `@` goes to
OpenBLAS, whose kernels for CPUs with FMA round (N, 3) x (3, 3) products differently from the
SSE ones, and `np.sin` / `np.cos` take CPU-specific SIMD paths; elementwise products and sums,
`np.sqrt` and comparisons are IEEE operations element by element and the same everywhere. So
what the geometry feeds the solver (rotations, transformed vertices and points, distances) is
computed here from those alone, and sines from a fixed polynomial.
"""

from __future__ import annotations

import math

import numpy as np

# pi/2 in three parts (Cody & Waite): k * PIO2_1 is exact for the |k| a rotation angle has.
_PIO2_1 = 1.5707963267341256e+00
_PIO2_2 = 6.0771005065061922e-11
_PIO2_3 = 2.0222662487959506e-21
# Taylor coefficients to degree 19 / 18: below 1e-16 relative on |r| <= pi/4.
_SIN = [(-1) ** k / math.factorial(2 * k + 1) for k in range(10)]
_COS = [(-1) ** k / math.factorial(2 * k) for k in range(10)]


def _poly(coefficients, x2):
    acc = np.zeros_like(x2) + coefficients[-1]
    for c in reversed(coefficients[:-1]):
        acc = acc * x2 + c
    return acc


def _sin_cos_scalar(a: float) -> tuple[float, float]:
    k = math.floor(a / (0.5 * math.pi) + 0.5)
    r = ((a - k * _PIO2_1) - k * _PIO2_2) - k * _PIO2_3
    r2 = r * r
    s, c = _SIN[-1], _COS[-1]
    for cs, cc in zip(reversed(_SIN[:-1]), reversed(_COS[:-1])):
        s, c = s * r2 + cs, c * r2 + cc
    s = r * s
    return ((s, c), (c, -s), (-s, -c), (-c, s))[int(k) % 4]


def sin_cos(angle):
    """(sin, cos) of angles in radians (a float or an array), the same bits on every CPU:
    reduced to [-pi/4, pi/4] by multiples of pi/2, then Horner polynomials, in IEEE float64
    operations only (a float in Python's, an array in NumPy's elementwise ones: the same)."""
    if np.ndim(angle) == 0:
        return _sin_cos_scalar(float(angle))
    a = np.asarray(angle, dtype=np.float64)
    k = np.floor(a / (0.5 * math.pi) + 0.5)  # the nearest multiple of pi/2
    r = ((a - k * _PIO2_1) - k * _PIO2_2) - k * _PIO2_3
    r2 = r * r
    s, c = r * _poly(_SIN, r2), _poly(_COS, r2)
    q = (k.astype(np.int64) % 4)
    sin = np.select([q == 0, q == 1, q == 2], [s, c, -s], -c)
    cos = np.select([q == 0, q == 1, q == 2], [c, -s, -c], s)
    return sin, cos


def acos(x: float) -> float:
    """arccos, the same bits on every CPU (the library's has CPU-specific variants): for x >= 0
    twice the arcsine of sqrt((1 - x) / 2), found by bisecting sin_cos's sine on [0, pi/4]
    (well conditioned there: 64 halvings from a fixed interval); pi minus it for x < 0."""
    x = min(max(float(x), -1.0), 1.0)
    if x < 0.0:
        return math.pi - acos(-x)
    y = math.sqrt(0.5 * (1.0 - x))
    lo, hi = 0.0, 0.25 * math.pi
    for _ in range(64):
        mid = 0.5 * (lo + hi)
        if _sin_cos_scalar(mid)[0] < y:
            lo = mid
        else:
            hi = mid
    return lo + hi  # twice the midpoint


def norm(v) -> float:
    """|v| of one vector (np.linalg.norm's is a BLAS dot product)."""
    return math.sqrt(sum(float(a) * float(a) for a in v))


def apply(points: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """points @ matrix.T (each row transformed by `matrix`), summed column by column in a fixed
    order instead of by BLAS."""
    points = np.asarray(points, dtype=np.float64)
    matrix = np.asarray(matrix, dtype=np.float64)
    out = points[..., 0:1] * matrix[:, 0]
    for j in range(1, matrix.shape[1]):
        out = out + points[..., j:j + 1] * matrix[:, j]
    return out


def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The matrix product a @ b, without BLAS."""
    return apply(np.asarray(b, dtype=np.float64).T, a).T


def dot_rows(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Row-wise dot products, the components summed in order."""
    out = u[..., 0] * v[..., 0]
    for j in range(1, u.shape[-1]):
        out = out + u[..., j] * v[..., j]
    return out


def norm_rows(v: np.ndarray) -> np.ndarray:
    return np.sqrt(dot_rows(v, v))


def closed_surface(faces: np.ndarray, vertices: np.ndarray) -> bool:
    """Whether triangles close a surface: after merging exactly equal vertices, every edge is
    shared by two triangles that run it in opposite directions. Integers and exact comparisons
    only (trimesh's own test, which merges within a tolerance, read the bundled rock as open
    under an emulated Haswell)."""
    _, index = np.unique(np.asarray(vertices, dtype=np.float64), axis=0, return_inverse=True)
    f = np.asarray(index).reshape(-1)[np.asarray(faces, dtype=np.int64)]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])]
    if len(f) == 0:
        return False
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    _, once = np.unique(directed, axis=0, return_counts=True)
    undirected = np.sort(directed, axis=1)
    _, twice = np.unique(undirected, axis=0, return_counts=True)
    return bool((once == 1).all() and (twice == 2).all())
