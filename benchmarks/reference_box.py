"""pbf's floating box against SPlisHSPlasH's: the same box released at the surface, both heaves.

    .venv/bin/python benchmarks/reference_box.py SPLASH_OUT [--threads 2] [--out DIR]

SPLASH_OUT is the folder `benchmarks/splishsplash_box.py --out SPLASH_OUT` wrote (run first, under
an interpreter with pysplishsplash; see its docstring); --out DIR: a pbf run of the same scene
already in DIR is reused. This script runs pbf on the same scene --
float_3d_archimedes.py's tank 0.8 x 0.5 x 0.8 m, water 0.28 m deep, a box 0.2 x H x 0.2 m at the
spacing, density and height SPLASH_OUT was run with -- but with the box released at rest touching
the surface (its bottom at the level, zero immersion), as SPlisHSPlasH's is, and prints both
solvers' heave side by side, measured the same way from the box's height sampled at 50 Hz:

- immersion: the part of the box's height under the water level, mean over the last second
  (Archimedes: the density ratio); the level from a volume balance, level0 + B^2 (level - bottom) /
  A, A the tank's area and level0 the undisturbed level (pbf: particles x spacing^3 / A;
  SPlisHSPlasH: its far top layer's median height + spacing / 2 when the box is lowered);
- the heave period from the zero crossings of the height about its final mean (first 2 s), and the
  first swings' extremes, whose ratios give the damping;
- the largest tilt of the box's axis from the vertical (over the run, and over the last second).

The first-principles period (float_3d_archimedes.py's bracket: no hydrodynamic added mass to
rho B^3 / 4, with pbf's remedy mass m_a = max(rho V - M, 0) in it) is printed with them.

A sphere (SPLASH_OUT run with --sphere): pbf runs float_3d_archimedes.py's sinking sphere in the
same tank (released with its top 0.01 m under the surface), and both spheres' lowest points over
the floor over the last second are printed.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from float_3d_archimedes import period_bracket, scene, sphere_scene, zero_crossings

ROOT = Path(__file__).resolve().parent.parent
B, AREA = 0.2, 0.8 * 0.8


def heave(t, y, tilt, level0, height, seconds):
    """The same measures for both solvers' series (t at 50 Hz, y the box's centre, tilt in deg)."""
    f = (level0 - (y - height / 2)) / (height * (1 - B * B / AREA))
    tail = t > seconds - 1.0
    s = y - y[tail].mean()
    zc = zero_crossings(t, s, 2.0)
    extremes = []
    edges = [0.0, *zc]
    for a, b in zip(edges, edges[1:] + [min(2.0, seconds)]):
        w = (t >= a) & (t <= b)
        if w.any():
            k = np.argmax(np.abs(s[w]))
            extremes.append(float(s[w][k]))
    return {"immersion": float(f[tail].mean()), "immersion_range": (float(f[tail].min()),
                                                                      float(f[tail].max())),
            "period": 2 * float(np.mean(np.diff(zc))) if len(zc) >= 3 else float("nan"),
            "crossings": zc, "extremes_mm": [1000 * e for e in extremes],
            "tilt": float(tilt.max()), "tilt_last": float(tilt[tail].max())}


def sinking(ref, m, out) -> None:
    """--sphere: where each solver's sphere rests over the floor over the last second."""
    ra, r, sp = ref["args"], ref["args"]["sphere"], ref["args"]["spacing"]
    frames = m["frames"]
    t = np.array([e["time"] for e in frames])
    gap = np.array([e["bodies"]["ball"]["position"][1] for e in frames]) - r
    rows = np.array(ref["rows"])
    rgap = rows[:, 2] - r
    last, rlast = t > t[-1] - 1.0, rows[:, 0] > rows[-1, 0] - 1.0
    print(f"sphere r = {r} m ({r / sp:.1f} spacings) of {ra['density']:g} kg/m^3 in a tank "
          f"{ra['tank']} m wide, water {ra['depth']} m, spacing {sp} m, {ra['seconds']} s")
    for name, g in (("pbf", gap[last]), ("SPlisHSPlasH", rgap[rlast])):
        print(f"{name:>12}: its lowest point {1000 * g.mean():.1f} mm over the floor "
              f"({g.mean() / sp:.2f} spacings; {1000 * g.min():.1f}-{1000 * g.max():.1f} mm) over "
              f"the last second")
    level = ref["level"]
    print(f"{'':>12}  SPlisHSPlasH's level {level:.4f} m at the release; its sphere's top "
          f"{1000 * (rows[-1, 2] + r - level):+.1f} mm from it at the end; its particles under the "
          f"sphere's middle at the end, mm over the floor: "
          f"{' '.join(f'{1000 * v:.0f}' for v in ref.get('under', []))}")
    print(f"{'':>12}  pbf: {m['particles']} particles, "
          f"{sum(e['wall_seconds'] for e in frames):.0f} s wall, frames in {out}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("splash", type=Path, help="splishsplash_box.py's --out folder")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    ref = json.loads((args.splash / "body.json").read_text())
    ra = ref["args"]
    spacing, density, height, seconds = ra["spacing"], ra["density"], ra["height"], ra["seconds"]

    out = Path(args.out or tempfile.mkdtemp(prefix="reference_box_")) / "out"
    toml = out.parent / "reference_box.toml"
    out.parent.mkdir(parents=True, exist_ok=True)
    if ra["sphere"]:
        text = sphere_scene(ra["sphere"], spacing, seconds, density, ra["tank"], ra["depth"])
    else:
        text = scene(spacing, seconds, density, height, submerged=0.0)
    if not (toml.exists() and toml.read_text() == text and (out / "manifest.json").exists()):
        toml.write_text(text)
        subprocess.run([sys.executable, "-m", "pbf_cli", "run", str(toml), "--out", str(out),
                        "-q", "--overwrite", "--threads", str(args.threads)], check=True, cwd=ROOT)
    m = json.loads((out / "manifest.json").read_text())
    frames = m["frames"]
    if ra["sphere"]:
        sinking(ref, m, out)
        return
    t = np.array([e["time"] for e in frames])
    y = np.array([e["bodies"]["cube"]["position"][1] for e in frames])
    q = np.array([e["bodies"]["cube"]["orientation"] for e in frames])  # w, x, y, z
    tilt = np.degrees(np.arccos(np.clip(1 - 2 * (q[:, 1] ** 2 + q[:, 3] ** 2), -1, 1)))
    ours = heave(t, y, tilt, m["particles"] * m["spacing"] ** 3 / AREA, height, seconds)

    rows = np.array(ref["rows"])
    rt, ry, r11 = rows[:, 0], rows[:, 2], rows[:, 10 + 4]
    rtilt = np.degrees(np.arccos(np.clip(r11, -1, 1)))
    keep = t <= rt[-1]
    theirs = heave(t[keep], np.interp(t[keep], rt, ry), np.interp(t[keep], rt, rtilt),
                   ref["level"], height, seconds)

    lo, hi = period_bracket(density * B * B * height, B * B * height, B)
    print(f"box 0.2 x {height} x 0.2 m of {density:g} kg/m^3 released at rest touching the "
          f"surface, spacing {spacing} m, {seconds} s; first principles {lo:.3f}-{hi:.3f} s")
    print(f"pbf: {m['particles']} particles, {sum(e['wall_seconds'] for e in frames):.0f} s wall; "
          f"SPlisHSPlasH: {ref['particles']} particles, level {ref['level']:.4f} m at the release, "
          f"the fluid's top speed then {ref['fluid_speed_at_release']:.3f} m/s")
    for name, r in (("pbf", ours), ("SPlisHSPlasH", theirs)):
        lo_i, hi_i = r["immersion_range"]
        print(f"{name:>12}: immersion {r['immersion']:.3f} ({lo_i:.3f}-{hi_i:.3f}; Archimedes "
              f"{density / 1000:.3f}), heave period {r['period']:.3f} s, first swings "
              f"{', '.join(f'{e:+.1f}' for e in r['extremes_mm'][:5])} mm, tilt <= "
              f"{r['tilt']:.1f} deg ({r['tilt_last']:.1f} in the last second)")
        print(f"{'':>12}  zero crossings {', '.join(f'{z:.3f}' for z in r['crossings'])} s")


if __name__ == "__main__":
    main()
