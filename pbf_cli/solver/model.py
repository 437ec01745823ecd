"""Solver parameters apart from state (the Warp Model/State split), built with NumPy only.

Everything here is derived once from the scene: kernel radius, particle volume normalised so the
seeding lattice sits exactly at rest density, the relaxation epsilon relative to the rest
sum |grad C|^2 (which makes it scale-free), and the wall tables that stand in for the neighbours
a particle is missing beyond each wall.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

# The measured crossovers (TWO_LEVEL_FROM, the CFL numbers of "auto") are in tuning.py.
from .tuning import AUTO_CFL, AUTO_CFL_LARGE, TWO_LEVEL_FROM  # noqa: F401

WALL_TABLE_SIZE = 1024
# The solver's arithmetic, in every scene's identity hash: bumped when a release changes the
# frames of scenes that did not change (3: strict IEEE kernels and fixed-point pair sums, the
# same bytes on every x86-64 CPU; issue 23), so --resume refuses a run an earlier one started.
NUMERICS = 3


CELL_RADII = 2  # the coarse correction's cell edge, in kernel radii h (solver/coarse.py)
MAX_CELLS_PER_PARTICLE = 4  # a domain whose coarse grid is larger runs without it


def coarse_shape(domain_extent, h: float) -> tuple[int, ...]:
    cell = CELL_RADII * h
    return tuple(max(int(math.ceil(e / cell)), 1) for e in domain_extent)


def coarse_fits(n: int, domain_extent, h: float) -> bool:
    """Whether the coarse grid is small next to the particles (its memory and sweeps)."""
    return math.prod(coarse_shape(domain_extent, h)) <= MAX_CELLS_PER_PARTICLE * max(n, 1)


def second_level_runs(coarse_correction: bool, n: int, domain_extent, h: float) -> bool:
    """Whether the coarse correction runs with its second level (solver/pbf.py): switched on,
    a grid that fits, and at least TWO_LEVEL_FROM particles."""
    return coarse_correction and n >= TWO_LEVEL_FROM and coarse_fits(n, domain_extent, h)


def resolve_cfl(cfl, second_level: bool) -> float | None:
    """solver.cfl as the number the run uses: "auto" -> AUTO_CFL_LARGE where the coarse
    correction's second level runs (second_level_runs), else AUTO_CFL; a number or None (fixed
    substeps) as it is."""
    if cfl != "auto":
        return cfl
    return AUTO_CFL_LARGE if second_level else AUTO_CFL


def poly6_norm(dim: int, h: float) -> float:
    """Poly6 W(r) = K (h^2 - r^2)^3, normalised for its own dimension."""
    return 315.0 / (64.0 * math.pi * h**9) if dim == 3 else 4.0 / (math.pi * h**8)


def spiky_grad_norm(dim: int, h: float) -> float:
    """|grad W_spiky|(r) = K (h - r)^2, from W = (15/(pi h^6)) (h-r)^3 in 3D, (10/(pi h^5)) in 2D."""
    return 45.0 / (math.pi * h**6) if dim == 3 else 30.0 / (math.pi * h**5)


def poly6(r: np.ndarray, dim: int, h: float) -> np.ndarray:
    q = np.clip(h * h - np.asarray(r, dtype=np.float64) ** 2, 0.0, None)
    return poly6_norm(dim, h) * q**3


def spiky_grad_mag(r: np.ndarray, dim: int, h: float) -> np.ndarray:
    q = np.clip(h - np.asarray(r, dtype=np.float64), 0.0, None)
    return spiky_grad_norm(dim, h) * q**2


def cubic_norm(dim: int, h: float) -> float:
    """Cubic spline (M4) with support h: W = K f(r/h), K = 8/(pi h^3) in 3D, 40/(7 pi h^2) in 2D."""
    return 8.0 / (math.pi * h**3) if dim == 3 else 40.0 / (7.0 * math.pi * h**2)


def cubic(r: np.ndarray, dim: int, h: float) -> np.ndarray:
    q = np.asarray(r, dtype=np.float64) / h
    inner = 6.0 * q**3 - 6.0 * q**2 + 1.0
    outer = 2.0 * np.clip(1.0 - q, 0.0, None) ** 3
    return cubic_norm(dim, h) * np.where(q <= 0.5, inner, outer)


def cubic_grad_mag(r: np.ndarray, dim: int, h: float) -> np.ndarray:
    """|dW/dr| of the cubic spline: 6K q (2 - 3q) / h inside q <= 1/2, 6K (1 - q)^2 / h outside."""
    q = np.asarray(r, dtype=np.float64) / h
    inner = q * (2.0 - 3.0 * q)
    outer = np.clip(1.0 - q, 0.0, None) ** 2
    return 6.0 * cubic_norm(dim, h) / h * np.where(q <= 0.5, inner, outer)


KERNELS = ("cubic", "poly6_spiky")


def kernel_value(kernel: str, r, dim: int, h: float) -> np.ndarray:
    """The density kernel W: cubic spline, or poly6 (the paper's mix)."""
    return cubic(r, dim, h) if kernel == "cubic" else poly6(r, dim, h)


def kernel_grad_mag(kernel: str, r, dim: int, h: float) -> np.ndarray:
    """|grad W| used for grad C: the cubic's own gradient, or spiky's (the paper's mix)."""
    return cubic_grad_mag(r, dim, h) if kernel == "cubic" else spiky_grad_mag(r, dim, h)


def lattice_offsets(dim: int, spacing: float, h: float) -> np.ndarray:
    """Offsets of all points of a regular lattice within the kernel radius (centre included)."""
    k = int(math.ceil(h / spacing))
    rng = np.arange(-k, k + 1) * spacing
    pts = np.array(list(itertools.product(rng, repeat=dim)))
    return pts[np.einsum("ij,ij->i", pts, pts) < h * h]


@dataclass(frozen=True)
class Model:
    dim: int
    kernel: str  # "cubic" or "poly6_spiky"
    spacing: float  # d [m]
    h: float  # kernel radius [m]
    rest_volume: float  # m / rho0 [m^dim]: makes sum_j V0 W_ij = 1 on the seeding lattice
    epsilon: float  # relaxation of eq. 11 [1/m^2]
    rest_grad_sq: float  # sum_k |grad_k C|^2 of a lattice particle at rest [1/m^2]
    rest_neighbours: int  # lattice neighbours within h, self excluded
    wall_density: np.ndarray  # (dim, T): F_c(rho), c lateral lattice dimensions
    wall_gradient: np.ndarray  # (dim, T): G_c(rho), perpendicular |grad| sum


def build_model(dim: int, spacing: float, kernel_ratio: float, relaxation: float,
                kernel: str = "cubic") -> Model:
    h = kernel_ratio * spacing
    offsets = lattice_offsets(dim, spacing, h)
    r = np.sqrt(np.einsum("ij,ij->i", offsets, offsets))
    rest_volume = 1.0 / kernel_value(kernel, r, dim, h).sum()
    # grad_{p_i} C_i = V0 sum_j grad W_ij vanishes by symmetry; each neighbour contributes V0 |grad W|.
    rest_grad_sq = float(np.sum((rest_volume * kernel_grad_mag(kernel, r[r > 0], dim, h)) ** 2))
    density, gradient = wall_tables(dim, spacing, h, kernel)
    return Model(dim, kernel, spacing, h, float(rest_volume), relaxation * rest_grad_sq,
                 rest_grad_sq, int(np.count_nonzero((r > 0) & (r < h))), density, gradient)


def wall_tables(dim: int, spacing: float, h: float,
                kernel: str = "cubic") -> tuple[np.ndarray, np.ndarray]:
    """Ghost-lattice sums beyond a wall as functions of the perpendicular distance rho.

    For c lateral dimensions, F_c(rho) = sum_{m in Z^c} W(sqrt(rho^2 + |m d|^2)) is the density a
    particle gets from one line (c = dim-1: a plane) of mirrored lattice points at perpendicular
    distance rho; G_c is the matching sum of the spiky gradient's perpendicular component. The
    lateral lattice moves with the particle, so a seeded lattice is exactly at rest density next
    to a wall and the term is smooth as particles slide along it.
    """
    rho = np.linspace(0.0, h, WALL_TABLE_SIZE)
    density = np.zeros((dim, WALL_TABLE_SIZE))
    gradient = np.zeros((dim, WALL_TABLE_SIZE))
    k = int(math.ceil(h / spacing))
    for c in range(dim):
        lateral = np.array(list(itertools.product(np.arange(-k, k + 1) * spacing, repeat=c)))
        lat_sq = (lateral**2).sum(axis=1) if c else np.zeros(1)
        r = np.sqrt(rho[:, None] ** 2 + lat_sq[None, :])
        density[c] = kernel_value(kernel, r, dim, h).sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            perpendicular = np.where(r > 0, rho[:, None] / r, 0.0)
        gradient[c] = (kernel_grad_mag(kernel, r, dim, h) * perpendicular).sum(axis=1)
    return density, gradient


DENSE_CELLS_PER_PARTICLE = 4  # use the linear cell index when cells <= this x particles


def cell_table_size(n: int, cells: int) -> tuple[bool, int]:
    """(dense, slots): the linear cell index for a small domain, else a hash table of ~2N slots."""
    if cells <= DENSE_CELLS_PER_PARTICLE * max(n, 64):
        return True, cells
    return False, 1 << max(int(2 * n - 1).bit_length(), 4)


def neighbour_capacity(rest_neighbours: int) -> int:
    """First guess at neighbours per particle; the grid grows it when a particle has more."""
    return int(rest_neighbours * 1.5) + 8


def estimate_memory(dim: int, n: int, spacing: float, kernel_ratio: float,
                    domain_size: tuple[float, ...], vorticity: bool = False) -> int:
    """Bytes the solver and the frame writer will hold, from counts alone (no allocation)."""
    h = kernel_ratio * spacing
    rest = len(lattice_offsets(dim, spacing, h)) - 1
    cells = math.prod(max(int(math.ceil(s / h)), 1) for s in domain_size)
    _, slots = cell_table_size(n, cells)
    list_slots = -(-neighbour_capacity(rest) // 8) * 8  # whole vectors (grid.LANES)
    per_particle = 4 * (8 * dim + 8 + list_slots + (3 if vorticity else 0))
    host = 8 * n * (3 * dim + 4)  # NumPy copies of a frame (float64 worst case) and its PLY
    return int(n * per_particle + 12 * slots + host + 64 * 2**20)


def estimated_compression(gravity: float, dt: float, spacing: float, depth: float,
                          iterations: int) -> float:
    """Rough steady compression of a column of `depth` under fixed iterations:
    (g dt^2 / d) (H / d) / iterations. Substeps buy far more than iterations."""
    return gravity * dt * dt * depth / (spacing * spacing * iterations)
