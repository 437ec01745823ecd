"""The README's picture of configs/obstacle_3d.toml, rendered from a run's frames:

    .venv/bin/pbf run configs/obstacle_3d.toml --out obstacle_out --frames 30
    .venv/bin/python benchmarks/render_obstacle_scene.py obstacle_out docs/obstacle_3d.png

Three frames seen from the side (x, y) and from above (x, z), particles coloured by speed, the
obstacle drawn from obstacles/NAME.ply (as written for Houdini or Blender). Needs the `plot`
extra (matplotlib).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import trimesh  # noqa: E402
from matplotlib.collections import PolyCollection  # noqa: E402

from pbf_cli.io.ply import read_ply  # noqa: E402


def main(run: Path, png: Path, picks=(0, 12, 24)) -> None:
    m = json.loads((run / "manifest.json").read_text())
    frames = {e["frame"]: e for e in m["frames"]}
    solids = [trimesh.load(run / o["file"]) for o in m.get("obstacles", [])]
    lo, hi = m["scene"]["domain"]["min"], m["scene"]["domain"]["max"]
    fig, axes = plt.subplots(2, len(picks), figsize=(3.3 * len(picks), 4.2),
                             gridspec_kw={"height_ratios": [hi[1] - lo[1], hi[2] - lo[2]]})
    for col, k in enumerate(picks):
        e = frames[k]
        f = read_ply(run / e["file"])
        speed = np.sqrt(f["vx"] ** 2 + f["vy"] ** 2 + f["vz"] ** 2)
        for row, (a, b) in enumerate(((0, 1), (0, 2))):
            ax = axes[row, col]
            xyz = np.column_stack([f["x"], f["y"], f["z"]])
            depth = xyz[:, 2] if row == 0 else -xyz[:, 1]
            order = np.argsort(depth)[::-1]  # far first
            for mesh in solids:
                v = mesh.vertices[:, [a, b]]
                ax.add_collection(PolyCollection(v[mesh.faces], facecolor="0.55",
                                                 edgecolor="none", zorder=1 if row else 3))
            ax.scatter(xyz[order, a], xyz[order, b], c=speed[order], s=1.0, cmap="viridis",
                       vmin=0, vmax=3, linewidths=0, zorder=2)
            ax.set_xlim(lo[a], hi[a])
            ax.set_ylim(lo[b], hi[b])
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            if row == 0:
                ax.set_title(f"t = {e['time']:.2f} s", fontsize=9)
    axes[0, 0].set_ylabel("side (x, y)", fontsize=8)
    axes[1, 0].set_ylabel("top (x, z)", fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=72)
    print(f"wrote {png}")


if __name__ == "__main__":
    main(Path(sys.argv[1]), Path(sys.argv[2]))
