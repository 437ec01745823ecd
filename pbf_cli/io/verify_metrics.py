"""`pbf verify --against OTHER --metrics`: two runs compared by their physics, frame by frame,
where their bytes cannot be equal (a GPU run, another Taichi release)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .ply import read_ply
from .verify import Report, determinism_difference, start_comparison

# What `pbf verify --against OTHER --metrics` compares, frame by frame, and how far two runs of
# the same scene may drift apart and still count as the same physics (docs/portability.md). A
# run is chaotic: particle positions diverge within a second from a one-ulp difference, but
# these integrals do not. Scales: h the kernel radius, L the domain's largest side, m the
# fluid's mass, g |gravity|, H the domain's height along gravity.
METRIC_TOLERANCES = {
    "mass": "relative 1e-9 (the same particles of the same mass)",
    "centroid": "0.25 h (the distance between the two centroids)",
    "kinetic_energy": "5 % of the larger, or 0.2 % of m g H where that is more",
    "mean_compression": "0.1 % (absolute, as the density error target)",
    "max_compression": "2 % (absolute: the peak is one particle)",
    "front": "0.5 h (the 99th percentile of x, robust to single droplets)",
}


def _frame_physics(path: Path) -> dict[str, float]:
    data = read_ply(path)
    xyz = np.stack([np.asarray(data[k], dtype=np.float64) for k in ("x", "y", "z")], axis=1)
    return {"centroid": xyz.mean(axis=0) if len(xyz) else np.zeros(3),
            "front": float(np.percentile(xyz[:, 0], 99.0)) if len(xyz) else 0.0}


def _scales(data: dict[str, Any]) -> dict[str, float]:
    scene = data.get("scene") or {}
    lo = np.asarray(scene.get("domain", {}).get("min", [0.0]), dtype=np.float64)
    hi = np.asarray(scene.get("domain", {}).get("max", [1.0]), dtype=np.float64)
    g = np.asarray(scene.get("solver", {}).get("gravity", [0.0]), dtype=np.float64)
    gn = float(np.sqrt((g * g).sum()))
    height = float(abs(((hi - lo) * g).sum()) / gn) if gn > 0 else float((hi - lo).max())
    mass = float(data.get("particles", 0)) * float(data.get("particle_mass", 0.0))
    return {"h": float(data.get("kernel_radius", 0.0)), "mass": mass,
            "energy": mass * gn * height}


def metric_differences(ea: dict, eb: dict, pa: dict, pb: dict, sa: dict, sb: dict) -> list[str]:
    """The quantities of one frame outside their tolerance, as 'name a vs b (tolerance)'."""
    out = []
    h = max(sa["h"], sb["h"])
    if not abs(sa["mass"] - sb["mass"]) <= 1e-9 * max(abs(sa["mass"]), abs(sb["mass"])):
        out.append(f"mass {sa['mass']:.6g} vs {sb['mass']:.6g} kg")
    d = float(np.sqrt(((pa["centroid"] - pb["centroid"]) ** 2).sum()))
    if not d <= 0.25 * h:
        out.append(f"centroid {d:.3g} m apart (tolerance 0.25 h = {0.25 * h:.3g} m)")
    if not abs(pa["front"] - pb["front"]) <= 0.5 * h:
        out.append(f"front {pa['front']:.4g} vs {pb['front']:.4g} m (tolerance 0.5 h = "
                   f"{0.5 * h:.3g} m)")
    ka, kb = ea.get("kinetic_energy"), eb.get("kinetic_energy")
    if isinstance(ka, (int, float)) and isinstance(kb, (int, float)):
        tol = max(0.05 * max(abs(ka), abs(kb)), 0.002 * max(sa["energy"], sb["energy"]))
        if not abs(ka - kb) <= tol:
            out.append(f"kinetic energy {ka:.4g} vs {kb:.4g} J (tolerance {tol:.3g} J)")
    for key, tol in (("mean_compression", 0.001), ("max_compression", 0.02)):
        va, vb = ea.get(key), eb.get(key)
        if isinstance(va, (int, float)) and isinstance(vb, (int, float)) and not abs(va - vb) <= tol:
            out.append(f"{key.replace('_', ' ')} {100 * va:.3g} % vs {100 * vb:.3g} % "
                       f"(tolerance {100 * tol:g} %)")
    return out


def compare_metrics(target: str | Path, against: str | Path) -> Report:
    """Frame-by-frame physics of two runs (METRIC_TOLERANCES): mass, centroid, kinetic energy,
    mean and max compression (from the manifests' frame entries) and front position (from the
    frames); the first frame and quantity that leave their tolerance are named."""
    report, (directory, mine, a), (other_dir, theirs, b) = start_comparison(target, against)
    sa, sb = _scales(mine), _scales(theirs)
    first_quantity = None
    for n in sorted(a.keys() & b.keys()):
        try:
            pa = _frame_physics(directory / a[n]["file"])
            pb = _frame_physics(other_dir / b[n]["file"])
        except (OSError, ValueError, KeyError) as err:
            report.bad(n, f"frame {n}: cannot read ({err})")
            continue
        diffs = metric_differences(a[n], b[n], pa, pb, sa, sb)
        if diffs:
            report.bad(n, f"frame {n}: " + "; ".join(diffs))
            if first_quantity is None:
                first_quantity = diffs[0].split(" ")[0] if not diffs[0].startswith(("mean", "max", "kinetic")) \
                    else " ".join(diffs[0].split(" ")[:2])
    report.frames = len(a.keys() & b.keys())
    if report.ok:
        report.summary = (f"{directory}: all {report.frames} frames' physics within tolerance of "
                          f"{against}")
    else:
        report.summary = (f"{directory}: {len(report.problems)} frame(s) outside the tolerances "
                          f"comparing {report.frames} frames with {against}; first: frame "
                          f"{report.first_bad}" + (f", {first_quantity}" if first_quantity else ""))
    note = determinism_difference(mine, theirs, against)
    if note:
        report.summary += "\n" + note.replace("; compare their physics with --metrics", "")
    return report
