"""SPH kernels as Taichi functions, each normalised for its own dimension (Mueller et al. 2003).

The constants come in as compile-time arguments so one source serves 2D and 3D; the NumPy twins
used for normalisation and tests live in model.py.
"""

import taichi as ti


@ti.func
def cubic_pair(r_sq: ti.f32, h: ti.template(), norm: ti.template(),
               unscaled: ti.template() = False):
    """(W, f) of the cubic spline with grad W = f r, from a single square root; zero for r >= h.

    Branch-free (both pieces evaluated, one selected) so that a loop over a neighbour list
    vectorises. Inside q <= 1/2, f = (6K/h^2)(3q - 2) needs no division and is finite at r = 0.
    `unscaled`: (W / K, f / (6K/h)), for a caller that folds the scales into its own constants
    (the fixed-point pair sums: one product fewer each)."""
    r_len = ti.sqrt(r_sq)
    q = r_len * (1.0 / h)
    a = ti.max(1.0 - q, 0.0)
    inner = q <= 0.5
    w, f = 0.0, 0.0
    if ti.static(unscaled):
        w = ti.select(inner, 6.0 * q * q * (q - 1.0) + 1.0, 2.0 * a * a * a)
        f = ti.select(inner, (1.0 / h) * (3.0 * q - 2.0), -(a * a) / ti.max(r_len, 1e-30))
    else:
        w = norm * ti.select(inner, 6.0 * q * q * (q - 1.0) + 1.0, 2.0 * a * a * a)
        f = ti.select(inner, (6.0 * norm / (h * h)) * (3.0 * q - 2.0),
                      -(6.0 * norm / h) * a * a / ti.max(r_len, 1e-30))
    return w, f


@ti.func
def poly6_spiky_pair(r_sq: ti.f32, h: ti.template(), poly6_norm: ti.template(),
                     spiky_norm: ti.template(), unscaled: ti.template() = False):
    """(W_poly6, f) with grad W_spiky = f r: the paper's mix, one square root, branch-free.
    f = 0 at r = 0, where the spiky gradient has no direction. `unscaled`: (W / poly6_norm,
    f / spiky_norm), as cubic_pair's."""
    d = ti.max(h * h - r_sq, 0.0)
    r_len = ti.sqrt(r_sq)
    s = ti.max(h - r_len, 0.0)
    w, f = 0.0, 0.0
    if ti.static(unscaled):
        w = d * d * d
        f = ti.select(r_len > 0.0, -(s * s) / ti.max(r_len, 1e-30), 0.0)
    else:
        w = poly6_norm * d * d * d
        f = ti.select(r_len > 0.0, -spiky_norm * s * s / ti.max(r_len, 1e-30), 0.0)
    return w, f


@ti.func
def hash_u32(x: ti.u32) -> ti.u32:
    """A 32-bit integer finaliser (lowbias32): counter-based randomness, no state."""
    x ^= x >> 16
    x *= ti.u32(0x7FEB352D)
    x ^= x >> 15
    x *= ti.u32(0x846CA68B)
    x ^= x >> 16
    return x


@ti.func
def hash_unit(seed: ti.u32, a: ti.u32, b: ti.u32, c: ti.u32) -> ti.f32:
    """Uniform in [0, 1) from (seed, a, b, c), e.g. (seed, particle id, step, axis)."""
    x = hash_u32(seed ^ hash_u32(a ^ hash_u32(b ^ hash_u32(c))))
    return ti.cast(x >> 8, ti.f32) * (1.0 / 16777216.0)
