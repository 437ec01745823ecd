"""TOML text -> Scene: each table read by its own function, every error naming the file and key."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path
from typing import Any

from ..errors import SceneError
from .schema import (
    DEFAULT_CFL,
    DEFAULT_CHEBYSHEV_RHO,
    DEFAULT_DENSITY_ERROR,
    DEFAULT_PEAK_ERROR,
    FIXED_RELAXATION,
    MAX_FRAMES,
    OUTPUT_ATTRIBUTES,
    TARGET_RELAXATION,
    WALLS,
    Box,
    Domain,
    Fluid,
    Oscillate,
    Output,
    Pusher,
    Scene,
    SceneInfo,
    Solver,
    Surface,
    Tensile,
    Viscosity,
    Vorticity,
    WallFriction,
    coarse_by_default,
)
from .inflow import WHEN_FULL
from .parse_flow import check_open_faces, parse_emitters, parse_open_faces, parse_sinks
from .shapes import BLOCK_SHAPES, parse_obstacles, parse_shaped_block
from .table import _box, _kind, _number, _Table


def _cfl(t: "_Table", default):
    """solver.cfl: a number in (0, 10], or "auto"."""
    if t.has("cfl") and isinstance(t.data["cfl"], str):
        return t.str("cfl", choices=("auto",))
    return t.float("cfl", default, lo=0.0, lo_open=True, hi=10.0)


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
    root.known = ["scene", "domain", "fluid", "solver", "pusher", "output", "obstacle",
                  "emitter", "sink", "body"]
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
    box = _box(t, dim)
    domain = Domain(box.min, box.max, parse_open_faces(t, dim))
    t.done()

    emitters = parse_emitters(root, src, dim, domain)
    sinks = parse_sinks(root, src, dim, domain)
    fluid = _fluid(root, src, dim, domain, has_emitters=bool(emitters))
    obstacles = parse_obstacles(root, src, dim, domain)
    from .bodies import parse_bodies  # issue 25: rigid bodies (scene/bodies.py)

    bodies = parse_bodies(root, src, dim, domain, obstacles, fluid.spacing)
    flow = bool(emitters or sinks or domain.open)
    if bodies and flow:
        raise SceneError(src, "body", "rigid bodies in a scene whose fluid comes and goes "
                                      "(emitters, sinks, open faces) are not supported yet")
    solver = _solver(root, src, dim, has_obstacles=bool(obstacles or bodies), has_flow=flow)
    check_open_faces(src, domain.open, solver.gravity, bool(emitters))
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
    if flow and "id" not in output.attributes:  # every frame of a changing count carries ids
        output = dataclasses.replace(output, attributes=output.attributes + ("id",))
    return Scene(info, domain, fluid, solver, pusher, output, obstacles, emitters, sinks,
                 source=src, bodies=bodies)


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


def _fluid(root: _Table, src: str, dim: int, domain: Box, has_emitters: bool = False) -> Fluid:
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
    max_particles = t.int("max_particles", None, lo=1, hi=2**31 - 1)
    when_full = t.str("when_full", "stop", choices=WHEN_FULL)
    if (max_particles is not None or t.has("when_full")) and not has_emitters:
        raise t.error("max_particles" if max_particles is not None else "when_full",
                      "a particle budget is for scenes with [[emitter]]: remove the key")
    raw_blocks = t.raw("block")
    if raw_blocks is None and has_emitters:
        if not has_d:
            raise t.error("spacing", "a scene with no [[fluid.block]] (emitters only) needs "
                                     "fluid.spacing: the lattice emitted fluid enters on")
        t.done()
        return Fluid((), None, spacing, rest_density, jitter, max_particles, when_full)
    if raw_blocks is None:
        raise t.error("block", "missing: expected one or more [[fluid.block]] tables")
    if not isinstance(raw_blocks, list) or not raw_blocks:
        raise t.error("block", "expected one or more [[fluid.block]] tables")
    blocks = []
    for i, raw in enumerate(raw_blocks):
        bt = _Table(src, f"fluid.block[{i}]", raw)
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
    return Fluid(tuple(blocks), particles, spacing, rest_density, jitter, max_particles,
                 when_full)


def _solver(root: _Table, src: str, dim: int, has_obstacles: bool = False,
            has_flow: bool = False) -> Solver:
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
                                 target and coarse_by_default(dim, has_obstacles)
                                 and not has_flow),
        cfl=_cfl(t, None if fixed else DEFAULT_CFL),
        max_substeps=t.int("max_substeps", 256, lo=1, hi=100_000),
        guard=t.bool("guard", True),
    )
    if kw["coarse_correction"] and has_obstacles:
        raise t.error("coarse_correction", "expected false (or no key) in a scene with "
                                           "[[obstacle]]: the coarse grid does not resolve them")
    if kw["coarse_correction"] and has_flow:
        raise t.error("coarse_correction", "expected false (or no key) in a scene with "
                                           "emitters, sinks or open faces: the coarse grid's "
                                           "particle lists are built for a fixed count")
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
