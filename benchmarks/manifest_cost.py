"""Cost per frame of recording a frame in the manifest, at up to 10,000 frames (issue 11).

Journal (what `pbf run` does): one appended, fsynced JSON line per frame; the whole manifest is
written at the start and at the end only. Whole rewrite (the old way): the manifest rewritten
atomically after every frame, so frame n costs O(n) and a run O(n^2).

    .venv/bin/python benchmarks/manifest_cost.py [--frames 10000] [--dir /tmp/x]

Prints the median seconds per frame in windows of 100 frames for the journal, and the cost of
one whole rewrite at the same manifest sizes; then the end-of-run compaction.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from pbf_cli.io.manifest import Manifest

# what a real frame entry holds (pbf run's frame statistics), about 400 bytes of JSON
ENTRY = {"file": "frame_0000.ply", "time": 0.0, "sha256": "0" * 64, "wall_seconds": 0.012345,
         "substeps": 4, "iterations": 4.0, "mean_density_ratio": 0.99876, "max_density_ratio":
         1.0123, "mean_compression": 0.00123, "max_compression": 0.0123, "solver_error":
         0.000456, "max_speed": 1.234, "cfl": 0.345, "kinetic_energy": 12.345}
HEADER = {"pbf_version": "x", "scene": {"k": list(range(50))}, "first_frame": 0,
          "last_frame": 0, "complete": False, "jobs": [{"status": "running"}]}


def entry(f: int) -> dict:
    return {"frame": f, **ENTRY, "file": f"frame_{f:06d}.ply", "time": f / 30}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=10_000)
    ap.add_argument("--dir", type=Path, default=None, help="folder to write in (default: /tmp)")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(dir=a.dir) as d:
        d = Path(d)
        m = Manifest(d, {**HEADER, "last_frame": a.frames})
        m.write()
        per = []
        for f in range(a.frames):
            t0 = time.perf_counter()
            m.append_frame(entry(f))
            per.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        m.write()
        compact = time.perf_counter() - t0
        print(f"journal: median seconds per frame, {a.frames} frames")
        marks = [0, a.frames // 10, a.frames // 2, a.frames - 100]
        for start in marks:
            w = per[start:start + 100]
            print(f"  frames {start:>6}..{start + len(w) - 1:<6} {statistics.median(w) * 1e3:8.3f} ms")
        print(f"  end-of-run compaction ({a.frames} entries): {compact * 1e3:.1f} ms")
        print("whole rewrite (the old way): one atomic write of the manifest at n frames")
        for n in (100, a.frames // 10, a.frames // 2, a.frames):
            big = Manifest(d / "old", {**HEADER}, [entry(f) for f in range(n)])
            (d / "old").mkdir(exist_ok=True)
            times = []
            for _ in range(5):
                t0 = time.perf_counter()
                big.write()
                times.append(time.perf_counter() - t0)
            print(f"  n = {n:>6}: {statistics.median(times) * 1e3:8.3f} ms per frame")


if __name__ == "__main__":
    main()
