"""2D rigid-body checks against hydrostatics: held bodies' forces and torques, roll decay.

    .venv/bin/python benchmarks/body_checks_2d.py held        # box held upright and tilted
    .venv/bin/python benchmarks/body_checks_2d.py circles     # circles held mid-depth
    .venv/bin/python benchmarks/body_checks_2d.py roll [--length 1.2] [--density 500]
    .venv/bin/python benchmarks/body_checks_2d.py release|drop [--density 100]

All in a tank 1.2 m wide (roll: --length), water 0.3 m deep, spacing 0.02, the default mode.

- held: a 0.2 x 0.1 m box of 500 kg/m^3, all axes fixed, centre at the water level (draft
  0.05 m), at 0, 5, 10 and 15 degrees: the fluid's mean force up and torque about the centre over
  the second half of 1 s (the impulses J, L per substep / dt), against rho g V_sub and
  -M g GM sin(theta), GM = B^2 / 12 d + d / 2 - H / 2.
- circles: circles of radius 0.05 and 0.1 m held mid-depth: the force up against rho g pi r^2.
- roll: the box (its density) at its equilibrium draft, x and y fixed, started at rest with
  1.22 rad/s: its angle every 0.04 s for 3 s, the zero crossings and the extremes (the
  decay), against the dry period 2 pi sqrt(I / (M g GM)) (no added inertia of the fluid).
- release: the box free, at its equilibrium draft, released tilted 10 degrees.
- drop: the box free, dropped tilted 20 degrees from 0.01 m above the water (its centre at
  0.36 m).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
SPACING = 0.02


def run(scene: dict, name: str, hook=None):
    """Run the scene in this process; the manifest's frames and the per-substep impulses."""
    from click.testing import CliRunner

    import pbf_cli.sim.bodies as sb
    from pbf_cli.commands import main
    from pbf_cli.farm.sweep import to_toml

    impulses = []
    original = sb.RigidBodies.finish

    def finish(self, j, l_, dt):
        impulses.append((j.copy() / dt, l_.copy() / dt))
        return original(self, j, l_, dt)

    sb.RigidBodies.finish = finish
    try:
        folder = Path(tempfile.mkdtemp(prefix=f"pbf-bodies-{name}-"))
        (folder / "scene.toml").write_text(to_toml(scene))
        result = CliRunner().invoke(main, ["run", str(folder / "scene.toml"), "--out",
                                           str(folder / "out"), "-q"], catch_exceptions=False)
        assert result.exit_code == 0, result.output
    finally:
        sb.RigidBodies.finish = original
    manifest = json.loads((folder / "out" / "manifest.json").read_text())
    return manifest["frames"], impulses


def tank(bodies, length=1.2, frames=20, fps=20):
    return {"scene": {"name": "checks", "dimension": 2, "frames": frames, "fps": fps},
            "domain": {"min": [0.0, 0.0], "max": [length, 0.5]},
            "fluid": {"spacing": SPACING, "block": [{"min": [0.0, 0.0], "max": [length, 0.3]}]},
            "body": bodies}


def box(density, **kw):
    return {"name": "box", "box": {"min": [-0.1, -0.05], "max": [0.1, 0.05]},
            "density": density, **kw}


def angle(e, name="box"):
    q = e["bodies"][name]["orientation"]
    return 2 * math.degrees(math.atan2(q[3], q[0]))


def held() -> None:
    mass, gm = 500 * 0.02, 0.2 ** 2 / (12 * 0.05) + 0.05 / 2 - 0.1 / 2
    for deg in (0.0, 5.0, 10.0, 15.0):
        _, imp = run(tank([box(500.0, translate=[0.6, 0.3], rotate=deg,
                               fixed_axes=["x", "y", "rz"])]), "held")
        half = imp[len(imp) // 2:]
        f = [j[0][1] for j, _ in half]
        t = [l_[0][0] for _, l_ in half]
        import numpy as np

        print(f"{deg:4.1f} deg: force up {np.mean(f):6.2f} N/m (rho g V = 98.10), torque "
              f"{np.mean(t):+.3f} +- {np.std(t):.3f} N m/m (-M g GM sin = "
              f"{-mass * 9.81 * gm * math.sin(math.radians(deg)):+.3f})", flush=True)


def circles() -> None:
    import numpy as np

    radii = (0.05, 0.1)
    bodies = [{"name": f"c{k}", "circle": {"centre": [0.0, 0.0], "radius": r},
               "translate": [0.3 + 0.6 * k, 0.15], "density": 1000.0,
               "fixed_axes": ["x", "y", "rz"]} for k, r in enumerate(radii)]
    _, imp = run(tank(bodies, length=1.2), "circles")
    half = imp[len(imp) // 2:]
    for k, r in enumerate(radii):
        f = float(np.mean([j[k][1] for j, _ in half]))
        print(f"radius {r} m ({r / SPACING:.1f} spacings): force up {f:.2f} N/m, "
              f"rho g pi r^2 = {1000 * 9.81 * math.pi * r * r:.2f}: ratio "
              f"{f / (1000 * 9.81 * math.pi * r * r):.3f}")


def oscillation(frames, name="box") -> None:
    a = [angle(e, name) for e in frames]
    t = [e["time"] for e in frames]
    zc = [t[i] - a[i] * (t[i + 1] - t[i]) / (a[i + 1] - a[i])
          for i in range(len(a) - 1) if a[i] * a[i + 1] < 0]
    ext = [(t[i], a[i]) for i in range(1, len(a) - 1) if (a[i] - a[i - 1]) * (a[i + 1] - a[i]) < 0]
    print("angle every 0.04 s [deg]:", " ".join(f"{x:+.1f}" for x in a[::2]))
    if len(zc) > 2:
        print(f"period from the zero crossings: {2 * (zc[-1] - zc[0]) / (len(zc) - 1):.3f} s "
              f"({', '.join(f'{z:.2f}' for z in zc)} s)")
    print("extremes [s, deg]:", ", ".join(f"({x:.2f}, {y:+.1f})" for x, y in ext[:12]))


def formula(density) -> float:
    d, b, h = density / 1000 * 0.1, 0.2, 0.1
    mass = density * b * h
    inertia = mass * (b * b + h * h) / 12
    gm = b * b / (12 * d) + d / 2 - h / 2
    return 2 * math.pi * math.sqrt(inertia / (mass * 9.81 * gm))


def roll(length, density) -> None:
    d = density / 1000 * 0.1
    frames, _ = run(tank([box(density, translate=[length / 2, 0.3 - d + 0.05],
                              angular_velocity=1.22, fixed_axes=["x", "y"])],
                         length=length, frames=150, fps=50), "roll")
    print(f"roll, tank {length} m, box {density} kg/m^3 (formula: {formula(density):.3f} s)")
    oscillation(frames)


def release(density, drop=False) -> None:
    d = density / 1000 * 0.1
    y, tilt = (0.36, 20.0) if drop else (0.3 - d + 0.05, 10.0)
    frames, _ = run(tank([box(density, translate=[0.6, y], rotate=tilt)],
                         frames=150, fps=50), "release")
    print(f"{'dropped' if drop else 'released'} at {tilt:.0f} deg, box {density} kg/m^3 "
          f"(formula: {formula(density):.3f} s)")
    oscillation(frames)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("check", choices=["held", "circles", "roll", "release", "drop"])
    ap.add_argument("--length", type=float, default=1.2)
    ap.add_argument("--density", type=float, default=None)
    args = ap.parse_args()
    if args.check == "held":
        held()
    elif args.check == "circles":
        circles()
    elif args.check == "roll":
        roll(args.length, args.density or 500.0)
    else:
        release(args.density or 100.0, drop=args.check == "drop")


if __name__ == "__main__":
    main()
