"""Scene files: TOML -> frozen dataclasses, every error naming its file and key path.

This module knows nothing of Taichi. Every TOML key maps to exactly one dataclass field; keys
that are not in the schema are rejected so that a typo is never silently ignored. Units are SI:
metres, seconds, kilograms per cubic metre.
"""

from __future__ import annotations

import bisect
import dataclasses
import hashlib
import json
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .solver.model import AUTO_CFL

WALLS = ("x-", "x+", "y-", "y+", "z-", "z+")
MAX_FRAMES = 10_000_000  # the largest scene.frames (and frame number anywhere)
OUTPUT_ATTRIBUTES = ("velocity", "density", "id")


class SceneError(ValueError):
    """A scene that cannot be simulated: one line naming the file, the key and what was expected."""

    def __init__(self, source: str, key: str, message: str):
        self.source, self.key, self.message = source, key, message
        where = f"{source}: {key}" if key else source
        super().__init__(f"{where}: {message}")


@dataclass(frozen=True)
class SceneInfo:
    name: str = "scene"
    dimension: int = 3  # 2 or 3
    frames: int = 120  # frames written after the initial one
    fps: float = 30.0  # frames per simulated second [1/s]
    seed: int = 0  # the only source of randomness (initial and boundary jitter)


@dataclass(frozen=True)
class Box:
    min: tuple[float, ...]  # [m]
    max: tuple[float, ...]  # [m]

    @property
    def size(self) -> tuple[float, ...]:
        return tuple(b - a for a, b in zip(self.min, self.max))

    @property
    def volume(self) -> float:
        return math.prod(self.size)


@dataclass(frozen=True)
class Shape:
    """A solid or a fluid shape: exactly one of box, sphere (3D) / circle (2D), polygon (2D),
    mesh (3D, a closed triangle mesh file), then scale, rotate, translate in that order."""

    kind: str  # "box", "sphere", "circle", "polygon" or "mesh"
    box_min: tuple[float, ...] = ()  # box [m]
    box_max: tuple[float, ...] = ()
    centre: tuple[float, ...] = ()  # sphere / circle [m]
    radius: float = 0.0  # sphere / circle [m]
    polygon: tuple[tuple[float, float], ...] = ()  # vertices [m], either winding
    mesh: str = ""  # the mesh file as written, relative to the scene file
    mesh_sha256: str = ""  # of the file's bytes: a changed mesh changes the scene's identity
    mesh_path: str = ""  # resolved path (not part of the scene's identity)
    scale: tuple[float, ...] = ()  # per axis, > 0
    rotate: tuple[float, ...] = ()  # degrees about x, y, z in that order (2D: about z)
    translate: tuple[float, ...] = ()  # [m]; an obstacle with keyframes moves from keyframe 0


@dataclass(frozen=True)
class Block(Box):
    velocity: tuple[float, ...] = ()  # initial velocity [m/s]; empty = at rest
    shape: Shape | None = None  # None: the box min..max; else min/max are the shape's bounds


@dataclass(frozen=True)
class Obstacle:
    """A solid the fluid cannot enter; it may translate along keyframes (linear between)."""

    name: str
    shape: Shape
    keyframes: tuple[tuple[float, tuple[float, ...]], ...] = ()  # ((t s, translation m), ...)
    repeat: bool = False  # loop the keyframe schedule

    @property
    def moving(self) -> bool:
        return len({k[1] for k in self.keyframes}) > 1

    def translation(self, t: float) -> tuple[float, ...]:
        """The translation [m] at time t [s] (the shape's own translate when not keyframed)."""
        if not self.keyframes:
            return self.shape.translate
        xa, xb, f = keyframe_segment(self.keyframes, self.repeat, t)
        return tuple(a + (b - a) * f for a, b in zip(xa, xb))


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


@dataclass(frozen=True)
class Fluid:
    blocks: tuple[Block, ...]
    particles: int | None = None  # exact total count (exactly one of particles / spacing)
    spacing: float | None = None  # initial lattice spacing [m]
    rest_density: float = 1000.0  # [kg/m^3]
    jitter: float = 0.0  # initial position jitter, fraction of the spacing, in [0, 0.5)


@dataclass(frozen=True)
class Tensile:
    """Artificial pressure s_corr = -k (W(r)/W(dq h))^n (Macklin & Mueller 2013, eq. 13-14)."""

    k: float = 0.1  # dimensionless (our constraint is rho/rho0 - 1, so k needs no rescaling)
    n: int = 4
    dq: float = 0.2  # |dq| as a fraction of the kernel radius


@dataclass(frozen=True)
class Viscosity:
    """XSPH: v_i += c sum_j (m/rho_j)(v_j - v_i) W_ij (eq. 17, volume-weighted so c is scale-free)."""

    c: float = 0.01  # dimensionless


@dataclass(frozen=True)
class Vorticity:
    """Vorticity confinement f = epsilon (N x omega) (eq. 15-16)."""

    epsilon: float = 0.0002  # [m/s]: f is an acceleration, omega a rate


@dataclass(frozen=True)
class WallFriction:
    """Wall shear tau = rho c_f |u_t|^2 on the particle layer touching a wall (bed friction).

    The layer is one spacing thick, so its tangential velocity obeys dv/dt = -c_f |v| v / d; the
    walls move only along their normals, so v is relative to the wall. Dimensionless, hence the
    same at any scale and resolution; c_f ~ 0.002-0.01 for water on smooth walls."""

    c_f: float = 0.005  # skin-friction coefficient, dimensionless


# The default contract: a scene that sets none of solver.iterations, max_density_error and cfl is
# simulated to this mean compression, with substeps chosen by this CFL number (README, "Modes").
DEFAULT_DENSITY_ERROR = 0.001
# "auto": 2 where the coarse correction's second level runs, else 1 (solver/model.py resolve_cfl)
DEFAULT_CFL = "auto"
# How the error target converges, unless the scene says otherwise (issue 12, README "Speed at
# equal error"): a smaller epsilon with Chebyshev acceleration of the Jacobi loop, and a bound on
# the most compressed particle so that the faster loop cannot trade the peak for the mean. Fixed
# mode keeps plain Jacobi at relaxation 1.0 (its iteration count is not checked by anything).
DEFAULT_PEAK_ERROR = 0.012
DEFAULT_CHEBYSHEV_RHO = 0.9
TARGET_RELAXATION = 0.25
FIXED_RELAXATION = 1.0


COARSE_REVISION = 2  # in the identity hash of a scene that runs the coarse correction


def coarse_by_default(dim: int, has_obstacles: bool) -> bool:
    """Whether the error-target mode runs the coarse-grid correction unless the scene says:
    in 3D without obstacles. Not with obstacles: cells of 2h do not resolve them
    (solver/coarse.py). Not in 2D: there it made a resting tank breathe (mean speed after
    1 s 0.041 against 0.014 m/s, iterations per substep up a fifth), for 7-10 % on the 2D
    dam breaks and a cost on small ones (README, "Speed at equal error")."""
    return dim == 3 and not has_obstacles


@dataclass(frozen=True)
class Solver:
    substeps: int = 4  # per frame (the minimum when cfl is set)
    iterations: int = 4  # constraint iterations per substep (fixed mode only)
    gravity: tuple[float, ...] = ()  # [m/s^2]; empty = -9.81 along y
    kernel: str = "cubic"  # "cubic" (one kernel for W and grad W) or "poly6_spiky" (the paper's)
    kernel_ratio: float = 2.0  # kernel radius h / particle spacing
    # epsilon / (rest sum_k |grad C|^2), eq. 11; FIXED_RELAXATION in fixed mode
    relaxation: float = TARGET_RELAXATION
    boundary_jitter: float = 0.001  # inward jitter of projected particles, fraction of spacing
    # Mean compression target; None = fixed iterations (only when `iterations` is given alone).
    max_density_error: float | None = DEFAULT_DENSITY_ERROR
    # The largest compression of any particle the error target also allows; None = mean only.
    max_peak_error: float | None = DEFAULT_PEAK_ERROR
    # Chebyshev acceleration of the Jacobi iteration (Wang 2015), spectral radius; None = off
    # (`chebyshev_rho = 0` in a scene; off by default in fixed mode).
    chebyshev_rho: float | None = DEFAULT_CHEBYSHEV_RHO
    min_iterations: int = 1
    max_iterations: int = 50
    # The lambda passes after a substep's first reuse its denominators (refreshed where a
    # particle is compressed past 5 %); False = recomputed every pass (the paper; fixed mode).
    reuse_denominators: bool = True
    # The bulk of the compression removed on a coarse grid before each substep's Jacobi loop
    # (solver/coarse.py); False = the loop alone (the paper; fixed mode, 2D, obstacles: the
    # parser's default is coarse_by_default()).
    coarse_correction: bool = True
    # max speed * dt / spacing; "auto" = model.resolve_cfl(); None = fixed substeps
    cfl: float | str | None = DEFAULT_CFL
    max_substeps: int = 256  # per frame; a frame that needs more fails (exit 1)
    guard: bool = True  # stop a run whose frames leave the stability bounds (pbf_cli/guard.py)
    tensile: Tensile | None = None
    viscosity: Viscosity | None = None
    vorticity: Vorticity | None = None
    wall_friction: WallFriction | None = None  # free-slip walls when absent

    @property
    def error_target(self) -> bool:
        return self.max_density_error is not None

    def as_fixed(self, substeps: int, iterations: int) -> "Solver":
        """This solver in fixed mode, as a scene with only `substeps` and `iterations` parses:
        no error target, no CFL, plain Jacobi at the fixed mode's relaxation (benchmarks)."""
        return dataclasses.replace(self, substeps=substeps, iterations=iterations,
                                   max_density_error=None, cfl=None, max_peak_error=None,
                                   chebyshev_rho=None, relaxation=FIXED_RELAXATION,
                                   reuse_denominators=False, coarse_correction=False)

    def as_error_target(self, dim: int, has_obstacles: bool = False) -> "Solver":
        """This solver with the error target's keys as a scene with no [solver] keys gets them
        (the other keys kept): the default mode laid over a fixed scene (benchmarks)."""
        d = Solver()
        return dataclasses.replace(self, coarse_correction=coarse_by_default(dim, has_obstacles),
                                   **{name: getattr(d, name) for name in (
            "max_density_error", "max_peak_error", "chebyshev_rho", "relaxation",
            "min_iterations", "max_iterations", "cfl", "max_substeps", "reuse_denominators")})

    def mode(self) -> str:
        """One line for `pbf validate`, the run's log and the manifest."""
        steps = (f"CFL {_cfl_text(self.cfl)}, {self.substeps}..{self.max_substeps} substeps per "
                 f"frame" if self.cfl is not None else f"{self.substeps} substeps per frame")
        if self.error_target:
            peak = (f", max {100 * self.max_peak_error:g} %" if self.max_peak_error is not None
                    else "")
            cheb = (f", Chebyshev rho {self.chebyshev_rho:g}" if self.chebyshev_rho is not None
                    else "")
            return (f"error target {100 * self.max_density_error:g} % mean compression{peak} "
                    f"({self.min_iterations}..{self.max_iterations} iterations{cheb}), {steps}")
        return f"fixed, {self.substeps} substeps x {self.iterations} iterations" + (
            f" (CFL {_cfl_text(self.cfl)} up to {self.max_substeps} substeps)"
            if self.cfl is not None else "")


@dataclass(frozen=True)
class Oscillate:
    amplitude: float  # [m]
    period: float  # [s]
    rest: float | None = None  # wall coordinate about which it oscillates [m]; default: inset


@dataclass(frozen=True)
class Pusher:
    wall: str  # x-, x+, y-, y+, z-, z+
    keyframes: tuple[tuple[float, float], ...] = ()  # ((time s, wall coordinate m), ...)
    repeat: bool = False
    oscillate: Oscillate | None = None

    @property
    def axis(self) -> int:
        return "xyz".index(self.wall[0])

    @property
    def side(self) -> int:
        """+1 for the upper wall of its axis, -1 for the lower."""
        return 1 if self.wall[1] == "+" else -1


@dataclass(frozen=True)
class Surface:
    """A surface mesh per frame by splashsurf (the `surface` extra); lengths in particle radii
    (half the spacing), as splashsurf takes them."""

    smoothing_length: float = 2.0  # SPH smoothing length; its support, 2x this, is our kernel's
    cube_size: float = 0.75  # marching-cubes cell edge
    iso: float = 0.6  # iso value of the interpolated fluid fraction (1 inside the bulk)


@dataclass(frozen=True)
class Output:
    attributes: tuple[str, ...] = ("velocity", "density")
    checkpoint_every: int = 10  # frames between checkpoints; 0 = never
    surface: Surface | None = None  # surface_NNNN.ply beside each frame; None = none


@dataclass(frozen=True)
class Scene:
    scene: SceneInfo
    domain: Box
    fluid: Fluid
    solver: Solver
    pusher: Pusher | None
    output: Output
    obstacles: tuple[Obstacle, ...] = ()
    source: str = dataclasses.field(default="<scene>", compare=False)

    @property
    def dim(self) -> int:
        return self.scene.dimension

    def to_dict(self) -> dict[str, Any]:
        """The scene as loaded, defaults resolved: what the manifest records."""
        d = dataclasses.asdict(self)
        d.pop("source")
        if d["solver"]["wall_friction"] is None:
            del d["solver"]["wall_friction"]  # absent = off: older scenes keep their hashes
        if not d["solver"]["reuse_denominators"]:
            del d["solver"]["reuse_denominators"]  # likewise every pass's own (fixed mode)
        if d["solver"]["cfl"] == "auto" and not d["solver"]["coarse_correction"]:
            d["solver"]["cfl"] = AUTO_CFL  # what "auto" is without it: such scenes keep their hashes
        if not d["solver"]["coarse_correction"]:
            del d["solver"]["coarse_correction"]  # and the loop alone
        if d["output"]["surface"] is None:
            del d["output"]["surface"]
        for block in d["fluid"]["blocks"]:  # likewise a plain box block, and no obstacle
            if block["shape"] is None:
                del block["shape"]
            else:
                del block["shape"]["mesh_path"]
        if not d["obstacles"]:
            del d["obstacles"]
        for o in d.get("obstacles", ()):
            del o["shape"]["mesh_path"]  # the mesh's SHA-256 is its identity, not where it is
        return d

    def physics_hash(self) -> str:
        """SHA-256 of every resolved key except scene.frames (extending a run keeps its hash),
        scene.name (a label, not physics: a renamed scene still resumes) and
        output.checkpoint_every (it changes no byte of the output), so --resume can trust it."""
        d = self.to_dict()
        d["scene"].pop("frames")
        d["scene"].pop("name")
        d["output"].pop("checkpoint_every")
        if d["solver"].get("coarse_correction"):
            # The coarse correction's second level (solver/pbf.py, TWO_LEVEL_FROM) changed what
            # the key runs in 1cbae82's scenes: a run it started must not be resumed by this one.
            d["solver"]["coarse_revision"] = COARSE_REVISION
        text = json.dumps(d, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()

    def with_frames(self, frames: int) -> "Scene":
        return dataclasses.replace(self, scene=dataclasses.replace(self.scene, frames=frames))


# --------------------------------------------------------------------------- reading


def _cfl_text(cfl) -> str:
    return cfl if isinstance(cfl, str) else f"{cfl:g}"


def _cfl(t: "_Table", default):
    """solver.cfl: a number in (0, 10], or "auto"."""
    if t.has("cfl") and isinstance(t.data["cfl"], str):
        return t.str("cfl", choices=("auto",))
    return t.float("cfl", default, lo=0.0, lo_open=True, hi=10.0)


class _Table:
    """A TOML table being read: every key taken is checked, what is left over is an error."""

    def __init__(self, src: str, path: str, data: Any):
        self.src, self.path = src, path
        if not isinstance(data, dict):
            raise SceneError(src, path, f"expected a table, got {_kind(data)}")
        self.data = dict(data)
        self.known: list[str] = []  # every key the schema asked for, for the unknown-key error

    def _know(self, name: str) -> None:
        if name not in self.known:
            self.known.append(name)

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def error(self, name: str, message: str) -> SceneError:
        return SceneError(self.src, self.key(name), message)

    def has(self, name: str) -> bool:
        self._know(name)
        return name in self.data

    def raw(self, name: str, default: Any = None) -> Any:
        self._know(name)
        return self.data.pop(name, default)

    def table(self, name: str) -> "_Table | None":
        self._know(name)
        if name not in self.data:
            return None
        return _Table(self.src, self.key(name), self.data.pop(name))

    def int(self, name: str, default: Any = ..., lo: int | None = None, hi: int | None = None):
        self._know(name)
        if name not in self.data:
            return self._default(name, default, "an integer")
        v = self.data.pop(name)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.error(name, f"expected an integer, got {_kind(v)}")
        if abs(v) >= 10**18:  # no count or seed is this large; keeps messages one short line
            raise self.error(name, f"expected an integer of at most 18 digits, got {_show(v)}")
        _check_range(self, name, v, lo, hi, "an integer")
        return v

    def float(self, name: str, default: Any = ..., lo=None, hi=None, lo_open=False):
        self._know(name)
        if name not in self.data:
            return self._default(name, default, "a number")
        v = _number(self, name, self.data.pop(name))
        _check_range(self, name, v, lo, hi, "a number", lo_open)
        return v

    def bool(self, name: str, default: Any = ...):
        self._know(name)
        if name not in self.data:
            return self._default(name, default, "true or false")
        v = self.data.pop(name)
        if not isinstance(v, bool):
            raise self.error(name, f"expected true or false, got {_kind(v)}")
        return v

    def str(self, name: str, default: Any = ..., choices: tuple[str, ...] | None = None):
        self._know(name)
        if name not in self.data:
            return self._default(name, default, "a string")
        v = self.data.pop(name)
        if not isinstance(v, str):
            raise self.error(name, f"expected a string, got {_kind(v)}")
        if choices is not None and v not in choices:
            raise self.error(name, f"expected one of {', '.join(choices)}, got {v!r}")
        return v

    def vector(self, name: str, length: int, default: Any = ...) -> tuple[float, ...]:
        self._know(name)
        if name not in self.data:
            return self._default(name, default, f"a list of {length} numbers")
        v = self.data.pop(name)
        if not isinstance(v, list):
            raise self.error(name, f"expected a list of {length} numbers, got {_kind(v)}")
        if len(v) != length:
            raise self.error(name, f"expected a list of {length} numbers, got {len(v)}")
        return tuple(_number(self, f"{name}[{i}]", x) for i, x in enumerate(v))

    def _default(self, name: str, default: Any, what: str):
        if default is ...:
            raise self.error(name, f"missing: expected {what}")
        return default

    def done(self) -> None:
        if self.data:
            name = sorted(self.data)[0]
            known = ", ".join(self.known) if self.known else "none"
            raise self.error(name, f"unknown key (check the spelling); known keys here: {known}")


def _kind(v: Any) -> str:
    if isinstance(v, bool):
        return f"a boolean ({str(v).lower()})"
    if isinstance(v, dict):
        return "a table"
    if isinstance(v, list):
        return "a list"
    return f"{type(v).__name__} {_show(v)}"


def _show(v: Any) -> str:
    """A value for an error message: a 400-digit integer is described, not printed."""
    if isinstance(v, int) and not isinstance(v, bool) and abs(v) >= 10**18:
        return f"a {len(str(abs(v)))}-digit integer"
    return repr(v)


def _number(t: _Table, name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise t.error(name, f"expected a number, got {_kind(v)}")
    if isinstance(v, int) and abs(v) >= 10**300:  # float(v) would overflow (or nearly)
        raise t.error(name, f"expected a number of magnitude below 1e300, got {_show(v)}")
    if not math.isfinite(v):
        raise t.error(name, f"expected a finite number, got {v}")
    return float(v)


def _check_range(t, name, v, lo, hi, what, lo_open=False):
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise t.error(name, f"expected {what} {'>' if lo_open else '>='} {lo}, got {_show(v)}")
    if hi is not None and v > hi:
        raise t.error(name, f"expected {what} <= {hi}, got {_show(v)}")


def _box(t: _Table, dim: int, block: bool = False) -> Box:
    lo = t.vector("min", dim)
    hi = t.vector("max", dim)
    for a in range(dim):
        if not lo[a] < hi[a]:
            raise t.error("max", f"expected max > min on every axis, axis {'xyz'[a]} has "
                                 f"min {lo[a]} >= max {hi[a]}")
    if not block:
        return Box(lo, hi)
    return Block(lo, hi, t.vector("velocity", dim, default=(0.0,) * dim))


def load_scene(path: str | Path) -> Scene:
    """Read and validate a scene file. Raises SceneError with one clear line on any mistake."""
    path = Path(path)
    src = str(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise SceneError(src, "", "no such file") from None
    except IsADirectoryError:
        raise SceneError(src, "", "is a directory, expected a TOML scene file") from None
    except PermissionError:
        raise SceneError(src, "", "cannot read the file (permission denied)") from None
    except UnicodeDecodeError:
        raise SceneError(src, "", "not a text file (expected UTF-8 TOML)") from None
    except OSError as e:
        raise SceneError(src, "", f"cannot read the file ({e.strerror})") from None
    return parse_scene(text, src)


def parse_scene(text: str, src: str = "<scene>") -> Scene:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SceneError(src, "", f"TOML syntax error: {e}") from None
    root = _Table(src, "", data)
    # A misspelt table is reported as such, not as the missing table it was meant to be.
    root.known = ["scene", "domain", "fluid", "solver", "pusher", "output", "obstacle"]
    for name in data:
        if name not in root.known:
            raise root.error(name, "unknown key (check the spelling); known tables: "
                                   + ", ".join(root.known))

    t = root.table("scene") or _Table(src, "scene", {})
    info = SceneInfo(
        name=t.str("name", "scene"),
        dimension=t.int("dimension"),
        frames=t.int("frames", 120, lo=0, hi=MAX_FRAMES),
        fps=t.float("fps", 30.0, lo=0.0, lo_open=True, hi=1e6),
        seed=t.int("seed", 0, lo=0, hi=2**32 - 1),
    )
    if info.dimension not in (2, 3):
        raise t.error("dimension", f"expected 2 or 3, got {info.dimension}")
    t.done()
    dim = info.dimension

    t = root.table("domain")
    if t is None:
        raise SceneError(src, "domain", "missing: expected a [domain] table with min and max")
    domain = _box(t, dim)
    t.done()

    from .scene_shapes import parse_obstacles

    fluid = _fluid(root, src, dim, domain)
    obstacles = parse_obstacles(root, src, dim, domain)
    solver = _solver(root, src, dim, has_obstacles=bool(obstacles))
    pusher = _pusher(root, dim, domain, fluid)

    t = root.table("output") or _Table(src, "output", {})
    attrs = t.raw("attributes", ["velocity", "density"])
    if not isinstance(attrs, list) or not all(isinstance(a, str) for a in attrs):
        raise t.error("attributes", f"expected a list of strings, got {_kind(attrs)}")
    for a in attrs:
        if a not in OUTPUT_ATTRIBUTES:
            raise t.error("attributes", f"expected only {', '.join(OUTPUT_ATTRIBUTES)}; "
                                        f"got unknown attribute {a!r}")
    if len(set(attrs)) != len(attrs):
        raise t.error("attributes", "lists an attribute twice")
    output = Output(attributes=tuple(attrs), checkpoint_every=t.int("checkpoint_every", 10, lo=0,
                                                                          hi=MAX_FRAMES),
                    surface=_surface(t, dim))
    t.done()
    root.done()
    return Scene(info, domain, fluid, solver, pusher, output, obstacles, source=src)


def _surface(t: _Table, dim: int) -> Surface | None:
    s = t.table("surface")
    if s is None:
        return None
    if dim != 3:
        raise t.error("surface", "surfaces are 3D; a 2D scene cannot have one (remove the key)")
    surface = Surface(smoothing_length=s.float("smoothing_length", 2.0, lo=1.0, hi=8.0),
                      cube_size=s.float("cube_size", 0.75, lo=0.25, hi=4.0),
                      iso=s.float("iso", 0.6, lo=0.0, lo_open=True, hi=2.0))
    s.done()
    return surface


def _fluid(root: _Table, src: str, dim: int, domain: Box) -> Fluid:
    t = root.table("fluid")
    if t is None:
        raise SceneError(src, "fluid", "missing: expected a [fluid] table")
    has_n, has_d = t.has("particles"), t.has("spacing")
    if has_n == has_d:
        raise t.error("particles", "give exactly one of fluid.particles and fluid.spacing"
                                   + (", not both" if has_n else ""))
    particles = t.int("particles", None, lo=1, hi=2**31 - 1)  # int32 particle ids
    spacing = t.float("spacing", None, lo=0.0, lo_open=True)
    rest_density = t.float("rest_density", 1000.0, lo=0.0, lo_open=True)
    jitter = t.float("jitter", 0.0, lo=0.0, hi=0.49)
    raw_blocks = t.raw("block")
    if raw_blocks is None:
        raise t.error("block", "missing: expected one or more [[fluid.block]] tables")
    if not isinstance(raw_blocks, list) or not raw_blocks:
        raise t.error("block", "expected one or more [[fluid.block]] tables")
    blocks = []
    for i, raw in enumerate(raw_blocks):
        bt = _Table(src, f"fluid.block[{i}]", raw)
        from .scene_shapes import BLOCK_SHAPES, parse_shaped_block

        if isinstance(raw, dict) and any(k in raw for k in BLOCK_SHAPES[dim]):
            b = parse_shaped_block(bt, src, dim, domain)
        else:
            b = _box(bt, dim, block=True)
        bt.done()
        for a in range(dim):
            if b.shape is None and (b.min[a] < domain.min[a] or b.max[a] > domain.max[a]):
                raise bt.error("min" if b.min[a] < domain.min[a] else "max",
                               f"block lies outside the domain on axis {'xyz'[a]} "
                               f"(block {b.min[a]}..{b.max[a]}, domain "
                               f"{domain.min[a]}..{domain.max[a]})")
        blocks.append(b)
    t.done()
    return Fluid(tuple(blocks), particles, spacing, rest_density, jitter)


def _solver(root: _Table, src: str, dim: int, has_obstacles: bool = False) -> Solver:
    t = root.table("solver") or _Table(src, "solver", {})
    # Fixed counts only for those who ask: `iterations` without an error target. Otherwise the
    # error target and CFL stepping are on, at the defaults unless the scene sets them.
    fixed = t.has("iterations") and not t.has("max_density_error")
    target = not fixed
    kw: dict[str, Any] = dict(
        substeps=t.int("substeps", 4, lo=1, hi=100_000),
        iterations=t.int("iterations", 4, lo=1, hi=10_000),
        gravity=t.vector("gravity", dim, default=tuple(-9.81 if a == 1 else 0.0 for a in range(dim))),
        kernel=t.str("kernel", "cubic", choices=("cubic", "poly6_spiky")),
        kernel_ratio=t.float("kernel_ratio", 2.0, lo=1.2, hi=4.0),
        relaxation=t.float("relaxation", FIXED_RELAXATION if fixed else TARGET_RELAXATION,
                           lo=0.0, lo_open=True, hi=1e6),
        boundary_jitter=t.float("boundary_jitter", 0.001, lo=0.0, hi=0.1),
        max_density_error=t.float("max_density_error", None if fixed else DEFAULT_DENSITY_ERROR,
                                  lo=0.0, lo_open=True, hi=1.0),
        max_peak_error=t.float("max_peak_error", DEFAULT_PEAK_ERROR if target else None,
                               lo=0.0, lo_open=True, hi=1.0),
        chebyshev_rho=t.float("chebyshev_rho", DEFAULT_CHEBYSHEV_RHO if target else None,
                              lo=0.0, hi=0.999) or None,  # 0 = plain Jacobi
        # 2 in fixed mode, where it is unused: fixed scenes keep their identity hash.
        min_iterations=t.int("min_iterations", 2 if fixed else 1, lo=1, hi=10_000),
        max_iterations=t.int("max_iterations", 50, lo=1, hi=10_000),
        reuse_denominators=t.bool("reuse_denominators", target),
        coarse_correction=t.bool("coarse_correction",
                                 target and coarse_by_default(dim, has_obstacles)),
        cfl=_cfl(t, None if fixed else DEFAULT_CFL),
        max_substeps=t.int("max_substeps", 256, lo=1, hi=100_000),
        guard=t.bool("guard", True),
    )
    if kw["coarse_correction"] and has_obstacles:
        raise t.error("coarse_correction", "expected false (or no key) in a scene with "
                                           "[[obstacle]]: the coarse grid does not resolve them")
    if kw["max_peak_error"] is not None and kw["max_density_error"] is None:
        raise t.error("max_peak_error", "expected solver.max_density_error as well (the peak "
                                        "bound is part of the error target; fixed mode has none)")
    if kw["min_iterations"] > kw["max_iterations"]:
        raise t.error("min_iterations", f"expected <= solver.max_iterations "
                                        f"({kw['max_iterations']}), got {kw['min_iterations']}")
    if kw["cfl"] is not None and kw["substeps"] > kw["max_substeps"]:
        raise t.error("max_substeps", f"expected >= solver.substeps ({kw['substeps']}), "
                                      f"got {kw['max_substeps']}")
    s = t.table("tensile")
    if s is not None:
        kw["tensile"] = Tensile(k=s.float("k", 0.1, lo=0.0, hi=10.0), n=s.int("n", 4, lo=1, hi=16),
                                dq=s.float("dq", 0.2, lo=0.0, hi=0.99))
        s.done()
    s = t.table("viscosity")
    if s is not None:
        kw["viscosity"] = Viscosity(c=s.float("c", 0.01, lo=0.0, hi=1.0))
        s.done()
    s = t.table("vorticity")
    if s is not None:
        kw["vorticity"] = Vorticity(epsilon=s.float("epsilon", 0.0002, lo=0.0, hi=100.0))
        s.done()
    s = t.table("wall_friction")
    if s is not None:
        kw["wall_friction"] = WallFriction(c_f=s.float("c_f", 0.005, lo=0.0, hi=10.0))
        s.done()
    t.done()
    return Solver(**kw)


def _pusher(root: _Table, dim: int, domain: Box, fluid: Fluid) -> Pusher | None:
    t = root.table("pusher")
    if t is None:
        return None
    wall = t.str("wall", choices=WALLS[: 2 * dim])
    axis, side = "xyz".index(wall[0]), (1 if wall[1] == "+" else -1)
    lo, hi = domain.min[axis], domain.max[axis]
    home = hi if side > 0 else lo
    opposite = lo if side > 0 else hi
    has_k, has_o = t.has("keyframes"), t.has("oscillate")
    if has_k == has_o:
        raise t.error("keyframes", "give exactly one of pusher.keyframes and pusher.oscillate"
                                   + (", not both" if has_k else ""))
    keyframes: tuple[tuple[float, float], ...] = ()
    oscillate = None
    if has_k:
        raw = t.raw("keyframes")
        if not isinstance(raw, list) or not raw:
            raise t.error("keyframes", "expected a list of [time s, wall coordinate m] pairs")
        pts = []
        for i, p in enumerate(raw):
            if not isinstance(p, list) or len(p) != 2:
                raise t.error(f"keyframes[{i}]", "expected a pair [time s, wall coordinate m]")
            pts.append((_number(t, f"keyframes[{i}][0]", p[0]), _number(t, f"keyframes[{i}][1]", p[1])))
        if pts[0][0] < 0:
            raise t.error("keyframes[0]", f"expected a time >= 0, got {pts[0][0]}")
        for i in range(1, len(pts)):
            if not pts[i][0] > pts[i - 1][0]:
                raise t.error(f"keyframes[{i}]", f"expected keyframe times to increase, got "
                                                 f"{pts[i][0]} after {pts[i - 1][0]}")
        keyframes = tuple(pts)
        coords = [c for _, c in pts]
    else:
        o = t.table("oscillate")
        amplitude = o.float("amplitude", lo=0.0, lo_open=True)
        period = o.float("period", lo=0.0, lo_open=True)
        rest = o.float("rest", home - side * amplitude)
        o.done()
        oscillate = Oscillate(amplitude, period, rest)
        coords = [rest - amplitude, rest + amplitude]
    repeat = t.bool("repeat", False)
    t.done()
    key = "keyframes" if has_k else "oscillate"
    for c in coords:
        if not lo <= c <= hi:
            raise t.error(key, f"pusher would leave the domain: wall {wall} at {c} m, domain "
                               f"axis {wall[0]} spans {lo}..{hi}")
    # The fluid needs room: the pusher may not come within 10 % of the tank from the far wall.
    margin = 0.1 * (hi - lo)
    for c in coords:
        if side * (c - opposite) < margin:
            raise t.error(key, f"pusher would cross or crush against the opposite wall: wall "
                               f"{wall} at {c} m, opposite wall at {opposite} m")
    return Pusher(wall, keyframes, repeat, oscillate)
