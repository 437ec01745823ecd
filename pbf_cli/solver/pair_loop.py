"""The one neighbour loop of every pass, `pair_sum`, and the pair maths it calls.

The loop over a particle's list is branch-free and stores nothing, so LLVM vectorises it: slots
past the count are masked by `live`, and W and grad W are recomputed in each pass rather than
cached per pair (a store in the loop keeps it scalar: docs/decisions.md, "Pair caches").
Exactly coincident pairs have no gradient direction; a scalar loop after the vector one adds
them with a hashed antisymmetric direction.
"""

import taichi as ti

from .grid import LANES
from .kernels import cubic_pair, hash_unit, poly6_spiky_pair


def _is_vector(value) -> bool:
    """Whether a Taichi expression is a vector (at compile time; Taichi raises on a scalar's
    shape)."""
    try:
        value.get_shape()
        return True
    except Exception:  # noqa: BLE001
        return False


# Fixed-point pair sums: a unit is FIXED_ONE (2^-23 resolution, like float32 near 1), truncated
# toward zero (at most 2^-23 units a term: a bias below 1e-5 on a sum of 60); an i32 sum holds
# +-256 units. The density and gradient terms are bounded by the kernel's maxima; the delta
# terms (lambda without bound in a blow-up) are clamped to +-FIXED_CLAMP units first.
FIXED_BITS = 23
FIXED_ONE = float(1 << FIXED_BITS)
FIXED_CLAMP = 64.0 * FIXED_ONE


@ti.func
def to_fixed(v):
    """v (already in fixed units: the fixed terms fold FIXED_ONE into their constants)
    truncated toward zero to an integer."""
    return ti.cast(v, ti.i32)


@ti.data_oriented
class PairLoop:
    """Part of PBFSolver: its neighbour grid, kernel and particle ids are read from self."""

    @ti.func
    def pair_sum(self, nbrs: ti.template(), x: ti.template(), i, acc, term: ti.template(),
                 ties: ti.template(), fixed: ti.template() = None, units: ti.template() = ()):
        """acc + sum over i's neighbours of term(i, j, live, W_ij, grad W_ij, tie): the one pair
        loop of every pass. The loop over the list is branch-free and stores nothing, so LLVM
        vectorises it (slots past the count are masked by `live`, grad W is zero there and for
        coincident pairs). With `fixed` (a term in fixed units, called as fixed(i, j, live,
        W_ij, s, r) with grad W_ij = s r, FIXED_BITS bits below each component's natural
        `units`, the scale folded into its constants, clamped where it needs to be), the sum is
        taken in fixed point: integer sums are order-free, so LLVM vectorises the loop in strict
        IEEE arithmetic (sim/backend.py, "portable") and the result is the same whatever the vector
        width; without, the float sum runs in slot order (scalar: the order is the source's).
        Coincident pairs have no gradient direction; they are rare and, when `ties`, a scalar
        loop afterwards adds them (in float, `term` with tie=True) with a hashed antisymmetric
        direction."""
        xi = x[i]
        count = self.grid.neighbour_count[i]
        n_ties = 0
        if ti.static(len(units) == 0):
            for k in range(self.padded(count)):
                j, live, r, r_sq, w, f = self.pair_at(nbrs, x, i, k, count, xi)
                acc += term(i, j, live, w, self.live_gradient(r, r_sq, f, live), False)
                if ti.static(ties):
                    n_ties += self.live_tie(r_sq, live)
        else:
            width = ti.static(len(units))
            fixed_sum = ti.Vector.zero(ti.i32, width)
            for k in range(self.padded(count)):
                j, live, r, r_sq, w, f = self.pair_at(nbrs, x, i, k, count, xi, True)
                t = fixed(i, j, live, w, self.live_coefficient(r_sq, f, live), r, r_sq)
                if ti.static(width == 1 and not _is_vector(t)):
                    fixed_sum[0] += to_fixed(t)
                else:
                    for a in ti.static(range(width)):
                        fixed_sum[a] += to_fixed(t[a])
                if ti.static(ties):
                    n_ties += self.live_tie(r_sq, live)
            back = ti.static([u / FIXED_ONE for u in units])
            if ti.static(width == 1 and not _is_vector(acc)):
                acc += ti.cast(fixed_sum[0], ti.f32) * back[0]
            else:
                for a in ti.static(range(width)):
                    acc[a] += ti.cast(fixed_sum[a], ti.f32) * back[a]
        if ti.static(ties):
            if n_ties > 0:
                for k in range(count):
                    j, _, _, r_sq, w, _ = self.pair_at(nbrs, x, i, k, count, xi)
                    if self.is_tie(r_sq):
                        acc += term(i, j, True, w, self.tie_gradient_of(i, j), True)
        return acc

    @ti.func
    def pair_terms(self, r_sq, unscaled: ti.template() = False):
        """(W, f) with grad W = f r for one pair: the hot loop's single square root. `unscaled`:
        (W / w_scale, f / f_scale), the scales left to the fixed terms' constants."""
        w, f = 0.0, 0.0
        if ti.static(self.use_cubic):
            w, f = cubic_pair(r_sq, self.h, self.cubic_norm, unscaled)
        else:
            w, f = poly6_spiky_pair(r_sq, self.h, self.poly6_norm, self.spiky_norm, unscaled)
        return w, f

    @property
    def w_scale(self) -> float:
        """W over pair_terms' unscaled W."""
        return self.cubic_norm if self.use_cubic else self.poly6_norm

    @property
    def f_scale(self) -> float:
        """f over pair_terms' unscaled f."""
        return 6.0 * self.cubic_norm / self.h if self.use_cubic else self.spiky_norm

    @ti.func
    def neighbour_slot(self, nbrs: ti.template(), i, k, count):
        """Slot k of i's list, read in whole vectors: past the count it stands for i itself,
        and `live` is False so that the caller masks it out."""
        capacity = ti.static(nbrs.shape[0] // self.n)
        live = k < count
        return ti.select(live, nbrs[i * capacity + k], i), live

    @ti.func
    def pair_at(self, nbrs: ti.template(), x: ti.template(), i, k, count, xi,
                unscaled: ti.template() = False):
        """Slot k of i's list as the vector loops use it: (j, live, r = xi - x_j, |r|^2, W, f)
        with grad W = f r (W and f unscaled if `unscaled`: pair_terms)."""
        j, live = self.neighbour_slot(nbrs, i, k, count)
        r = xi - x[j]
        r_sq = r.norm_sqr()
        w, f = self.pair_terms(r_sq, unscaled)
        return j, live, r, r_sq, w, f

    @ti.func
    def padded(self, count):
        return (count + LANES - 1) // LANES * LANES

    @ti.func
    def is_tie(self, r_sq):
        """Exactly (or all but) coincident: grad W has no direction there."""
        return r_sq < (1e-6 * self.h) ** 2

    @ti.func
    def live_gradient(self, r, r_sq, f, live):
        """grad W = f r on a live slot of a non-coincident pair, else zero (the vector loops;
        coincident pairs are added by a scalar loop after them)."""
        return self.live_coefficient(r_sq, f, live) * r

    @ti.func
    def live_coefficient(self, r_sq, f, live):
        """s with grad W = s r (live_gradient without the product)."""
        return ti.select(live, ti.select(self.is_tie(r_sq), 0.0, f), 0.0)

    @ti.func
    def live_tie(self, r_sq, live):
        return ti.select(live, ti.select(self.is_tie(r_sq), 1, 0), 0)

    @ti.func
    def tie_gradient_of(self, i, j):
        return -self.tie_gradient * self.tie_direction(i, j)

    @ti.func
    def tie_direction(self, i, j):
        """A unit vector, antisymmetric in (i, j), for exactly coincident particles."""
        lo, hi = ti.min(self.ids[i], self.ids[j]), ti.max(self.ids[i], self.ids[j])
        d = ti.Vector.zero(ti.f32, self.dim)
        for a in ti.static(range(self.dim)):
            d[a] = hash_unit(ti.u32(self.seed), ti.u32(lo), ti.u32(hi), ti.u32(a)) - 0.5
        d = d / ti.max(d.norm(), 1e-6)
        if self.ids[i] > self.ids[j]:
            d = -d
        return d

    @ti.func
    def density_term(self, i, j, live, w, g, tie: ti.template()):
        return ti.select(live, self.rest_volume * w, 0.0)

    @ti.func
    def density_fixed(self, i, j, live, w, s, r, r_sq):
        """density_term in fixed units (FIXED_ONE a unit), from the unscaled W (pair_terms)."""
        return ti.select(live, ti.static(self.rest_volume * FIXED_ONE * self.w_scale) * w, 0.0)
