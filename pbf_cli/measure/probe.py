"""`pbf probe`: the water depth over points of the floor against time, read from a run's frames.

The depth over (x, z) is the water volume above that point per unit area, smoothed over the
kernel radius h: depth = sum_j V_j W(|horizontal offset_j|), with V_j = spacing^dim (a particle's
rest volume) and W the cubic spline normalised in the horizontal plane (2D: along x), so a
uniform layer of depth H reads H. Like a wave gauge it counts all the water over the point.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path


def horizontal_kernel(r, dims: int, h: float):
    """Cubic spline (support h) normalised in `dims` = 1 or 2 dimensions."""
    import numpy as np

    q = np.asarray(r, dtype=np.float64) / h
    f = np.where(q <= 0.5, 6.0 * q**3 - 6.0 * q**2 + 1.0, 2.0 * np.clip(1.0 - q, 0.0, None) ** 3)
    norm = 4.0 / (3.0 * h) if dims == 1 else 40.0 / (7.0 * math.pi * h**2)
    return norm * f


def probe_depths(directory: Path, points: list[tuple[float, ...]]):
    """(times, depths (frames, probes)) of a run folder; ValueError with a reason."""
    import numpy as np

    from ..io.ply import read_ply

    directory = Path(directory)
    try:
        manifest = json.loads((directory / "manifest.json").read_text())
        frames, dim = manifest["frames"], int(manifest["dimension"])
        spacing, h = float(manifest["spacing"]), float(manifest["kernel_radius"])
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{directory}: no readable manifest.json of a pbf run ({e})") from None
    if not frames:
        raise ValueError(f"{directory}: the manifest lists no frame")
    for p in points:
        if len(p) != dim - 1:
            raise ValueError(f"--at: a {dim}D run needs {'X' if dim == 2 else 'X,Z'}, got "
                             f"{','.join(f'{v:g}' for v in p)}")
    volume = spacing**dim
    times, depths = [], []
    for e in frames:
        try:
            f = read_ply(directory / e["file"])
        except (OSError, ValueError) as err:
            raise ValueError(f"{directory / e['file']}: unreadable frame ({err})") from None
        horiz = np.column_stack([f["x"], f["z"]])[:, : dim - 1].astype(np.float64)
        row = []
        for p in points:
            r = np.linalg.norm(horiz - np.asarray(p), axis=1)
            row.append(float(volume * horizontal_kernel(r, dim - 1, h).sum()))
        times.append(float(e["time"]))
        depths.append(row)
    return np.array(times), np.array(depths)


def probe_lines(times, depths, names: list[str], spacing: float) -> list[str]:
    """Each probe's maximum and when the water first reached it (depth > 1 spacing)."""
    import numpy as np

    lines = []
    for k, n in enumerate(names):
        wet = np.flatnonzero(depths[:, k] > spacing)
        first = f"{times[wet[0]]:.3f} s" if len(wet) else "never"
        lines.append(f"probe {n}: max depth {depths[:, k].max():.4f} m at "
                     f"{times[int(depths[:, k].argmax())]:.3f} s, wet (> 1 spacing) from {first}")
    return lines


def write_probe_csv(path: Path, times, depths, names: list[str]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["time_s"] + [f"depth_m_at_{n}" for n in names])
        for t, row in zip(times, depths):
            w.writerow([f"{t:.6g}"] + [f"{d:.6g}" for d in row])


def plot_probes(path: Path, times, depths, names: list[str]) -> None:
    """Depth against time, one line per probe (matplotlib: the `plot` extra)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for k, n in enumerate(names):
        ax.plot(times, depths[:, k], label=f"at {n} m")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("water depth [m]")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
