"""Archimedes in 3D, and the heave period: a box of 500 kg/m^3 released in a small tank.

    .venv/bin/python benchmarks/float_3d_archimedes.py [--spacing 0.04] [--seconds 3]
        [--density 500] [--height 0.1] [--out DIR] [--threads 1]
    .venv/bin/python benchmarks/float_3d_archimedes.py --sphere 0.05 --density 1200
        [--spacing 0.025] [--tank 0.3] [--depth 0.2] [--seconds 3]

A box 0.2 x H x 0.2 m (H = --height; its density given) released with its bottom 0.02 m below
the surface of a resting tank 0.8 x 0.5 x 0.8 m, 0.28 m deep (at spacing 0.04: about 3,000
particles, the box 5 spacings across). Prints the part of the box's volume below the water
level over the last second against the density ratio (Archimedes: whatever its tilt), its
largest tilt, and its heave period (from the zero crossings of its height about the mean,
over the first 1.5 s) against the first-principles T = 2 pi sqrt((M + m_a + m_h) / (rho g A)),
A the waterline area (upright), m_a the light body's added inertia of the remedy
(sim/bodies.py) and m_h the hydrodynamic added mass, bracketed: 0 (no fluid moves with the
box) and rho B^3 / 4 (about that of a square plate of side B at a free surface: half the
deeply submerged plate's 0.48 rho B^3; an estimate, not a published figure for this case).
H = 0.1 floats upright (B/H = 2 is stable at half density); a cube (H = 0.2) of half the
water's density is not stable upright, and turns to float edge-up.

--sphere R: a sphere of radius R (its density given) released with its top 0.01 m below the
surface in the middle of a tank --tank wide and long, water --depth deep: its gap over the floor
(in spacings and mm) and speed every 0.25 s, and over the last second its mean gap, the gap's
range and its largest speed (a sinking sphere: does it reach the floor, and rest there?).

The water level is from a volume balance (the fluid's volume at rest density, particles x
spacing^3, plus the box's part below the level, over the tank's area), not the surface
particles, which stand about a quarter spacing off it; the box's part below a level is
counted on a 40^3 lattice of points in it at its pose.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path

from sink_report import print_sinking

ROOT = Path(__file__).resolve().parent.parent


def scene(spacing: float, seconds: float, density: float, height: float,
          submerged: float = 0.02) -> str:
    sys.path.insert(0, str(ROOT))
    from pbf_cli.farm.sweep import to_toml

    depth, b = 0.28, 0.2
    bottom = depth - submerged
    half = [b / 2, height / 2, b / 2]
    return to_toml({
        "scene": {"name": "float_cube", "dimension": 3, "frames": int(round(seconds * 50)),
                  "fps": 50},
        "domain": {"min": [0.0, 0.0, 0.0], "max": [0.8, 0.5, 0.8]},
        "fluid": {"spacing": spacing, "block": [{"min": [0.0, 0.0, 0.0],
                                                 "max": [0.8, depth, 0.8]}]},
        "body": [{"name": "cube", "box": {"min": [-x for x in half], "max": half},
                  "translate": [0.4, bottom + height / 2, 0.4], "density": density}],
    })


def sphere_scene(radius, spacing, seconds, density, tank, depth) -> str:
    sys.path.insert(0, str(ROOT))
    from pbf_cli.farm.sweep import to_toml

    return to_toml({
        "scene": {"name": "sink_3d", "dimension": 3, "frames": int(round(seconds * 20)),
                  "fps": 20},
        "domain": {"min": [0.0, 0.0, 0.0], "max": [tank, depth + 0.1, tank]},
        "fluid": {"spacing": spacing, "block": [{"min": [0.0, 0.0, 0.0],
                                                 "max": [tank, depth, tank]}]},
        "body": [{"name": "ball", "sphere": {"centre": [0.0, 0.0, 0.0], "radius": radius},
                  "translate": [tank / 2, depth - 0.01 - radius, tank / 2],
                  "density": density}],
    })


def zero_crossings(t, s, until: float) -> list[float]:
    """The times s (a height about its mean) crosses zero up to `until`, interpolated."""
    return [t[i] - s[i] * (t[i + 1] - t[i]) / (s[i + 1] - s[i])
            for i in range(len(s) - 1) if t[i] <= until and s[i] * s[i + 1] < 0]


def period_bracket(mass: float, volume: float, b: float, rho: float = 1000.0,
                   g: float = 9.81) -> tuple[float, float]:
    """The first-principles heave period of a B x B box, with the remedy's m_a in its mass:
    no hydrodynamic added mass to rho B^3 / 4 (module docstring)."""
    m_a = max(rho * volume - mass, 0.0)
    lo = 2 * math.pi * math.sqrt((mass + m_a) / (rho * g * b * b))
    hi = 2 * math.pi * math.sqrt((mass + m_a + rho * b ** 3 / 4) / (rho * g * b * b))
    return lo, hi


def sink(args) -> None:
    import numpy as np

    out = Path(args.out or tempfile.mkdtemp(prefix="sink_3d_")) / "out"
    toml = out.parent / "sink_3d.toml"
    out.parent.mkdir(parents=True, exist_ok=True)
    spacing = args.spacing or 0.025
    toml.write_text(sphere_scene(args.sphere, spacing, args.seconds, args.density, args.tank,
                                 args.depth))
    subprocess.run([sys.executable, "-m", "pbf_cli", "run", str(toml), "--out", str(out), "-q",
                    "--overwrite", "--threads", str(args.threads)], check=True, cwd=ROOT)
    m = json.loads((out / "manifest.json").read_text())
    frames, sp, n, r = m["frames"], m["spacing"], m["particles"], args.sphere
    net = (args.density - 1000.0) * 9.81 * 4 / 3 * math.pi * r ** 3
    print(f"sphere r = {r} m ({r / sp:.1f} spacings) of {args.density:g} kg/m^3 (net weight "
          f"{net:.2f} N), spacing {sp} m ({n} particles), tank {args.tank} m, water "
          f"{args.depth} m, {args.seconds} s, wall {sum(e['wall_seconds'] for e in frames):.0f} s")
    print_sinking(frames, r, sp, 20.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spacing", type=float, default=None,
                    help="particle spacing [m] (box: 0.04, --sphere: 0.025)")
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--density", type=float, default=500.0)
    ap.add_argument("--height", type=float, default=0.1)
    ap.add_argument("--out", default=None)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--sphere", type=float, default=None, help="a sphere of this radius [m]")
    ap.add_argument("--tank", type=float, default=0.3, help="--sphere: the tank's width [m]")
    ap.add_argument("--depth", type=float, default=0.2, help="--sphere: the water's depth [m]")
    args = ap.parse_args()
    if args.sphere is not None:
        sink(args)
        return
    import numpy as np

    out = Path(args.out or tempfile.mkdtemp(prefix="float_cube_")) / "out"
    toml = out.parent / "float_cube.toml"
    out.parent.mkdir(parents=True, exist_ok=True)
    toml.write_text(scene(args.spacing or 0.04, args.seconds, args.density, args.height))
    subprocess.run([sys.executable, "-m", "pbf_cli", "run", str(toml), "--out", str(out), "-q",
                    "--overwrite", "--threads", str(args.threads)], check=True, cwd=ROOT)
    m = json.loads((out / "manifest.json").read_text())
    frames, sp, n = m["frames"], m["spacing"], m["particles"]
    b, rho, g = 0.2, 1000.0, 9.81
    mass = m["bodies"][0]["mass"]
    t = np.array([e["time"] for e in frames])
    y = np.array([e["bodies"]["cube"]["position"][1] for e in frames])
    q = np.array([e["bodies"]["cube"]["orientation"] for e in frames])
    tilt = np.degrees(2 * np.arccos(np.clip(np.abs(q[:, 0]), 0, 1)))
    tail = t > t[-1] - 1.0
    h = args.height
    k = (np.arange(40) + 0.5) / 40 - 0.5
    lattice = np.stack(np.meshgrid(k * b, k * h, k * b, indexing="ij"), -1).reshape(-1, 3)
    volume = b * b * h

    def below(e, level):  # the box's volume below the level at the frame's pose
        w, x, yq, z = e["bodies"]["cube"]["orientation"]
        r = np.array([[1 - 2 * (yq * yq + z * z), 2 * (x * yq - z * w), 2 * (x * z + yq * w)],
                      [2 * (x * yq + z * w), 1 - 2 * (x * x + z * z), 2 * (yq * z - x * w)],
                      [2 * (x * z - yq * w), 2 * (yq * z + x * w), 1 - 2 * (x * x + yq * yq)]])
        height = lattice @ r[1] + e["bodies"]["cube"]["position"][1]
        return volume * float((height < level).mean())

    fractions = []
    for e in [e for e, keep in zip(frames, tail) if keep]:
        level = 0.28
        for _ in range(30):  # level * A = fluid + the part below it (a fixed point)
            level = (n * sp ** 3 + below(e, level)) / (0.8 * 0.8)
        fractions.append(below(e, level) / volume)
    frac = float(np.mean(fractions))
    ratio = args.density / rho
    print(f"spacing {sp} m ({n} particles), box 0.2 x {h} x 0.2 m, {args.seconds} s, wall "
          f"{sum(e['wall_seconds'] for e in frames):.0f} s")
    print(f"volume below the level / the box's, over the last second: {frac:.3f} "
          f"(Archimedes: {ratio:.3f}; range {min(fractions):.3f}-{max(fractions):.3f}); "
          f"level {level:.4f} m, the box's height range {np.ptp(y[tail]) / sp:.2f} spacings, "
          f"largest tilt {tilt[tail].max():.1f} deg (all run {tilt.max():.1f})")
    s = y - y[tail].mean()
    early = t <= 1.5
    zc = zero_crossings(t, s, 1.5)
    lo, hi = period_bracket(mass, volume, b)
    if len(zc) >= 3:
        period = 2 * float(np.mean(np.diff(zc)))
        print(f"heave period {period:.3f} s from {len(zc)} zero crossings "
              f"({', '.join(f'{z:.2f}' for z in zc)} s); first principles: {lo:.3f} s "
              f"(m_h = 0) to {hi:.3f} s (m_h = rho B^3/4)")
    else:
        print(f"heave: fewer than 3 zero crossings in 1.5 s ({zc}); first principles "
              f"{lo:.3f}-{hi:.3f} s")
    print("height over the first 1.5 s [mm about the mean]:",
          " ".join(f"{1000 * a:+.1f}" for a in s[early][::2]))


if __name__ == "__main__":
    main()
