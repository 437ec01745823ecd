"""Seconds per preview frame: pbf's splat preview against matplotlib scatter plots (2D and 3D).

    .venv/bin/python benchmarks/preview_speed.py RUN_DIR [FRAME] [--size 1280x720] [--repeat 3]

RUN_DIR is a finished `pbf run` folder (e.g. of configs/dam_break_3d.toml); prints the median
seconds of each way of drawing the same frame to a PNG of the same size.
"""

from __future__ import annotations

import argparse
import io
import statistics
import time

from pbf_cli.look.preview import Previewer, colouring, frame_values, parse_size, write_png
from pbf_cli.look.run_folder import Run


def timed(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run")
    ap.add_argument("frame", nargs="?", default=None)
    ap.add_argument("--size", default="1280x720")
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run = Run.open(a.run)
    entries = run.select(a.frame) if a.frame else run.entries[-1:]
    w, h = parse_size(a.size)
    frame = run.read(entries[0])
    speed = frame_values(frame, "speed", a.run)
    p = frame.positions
    print(f"{a.run} frame {frame.index}: {len(p):,} particles, {w}x{h}, median of {a.repeat}")

    def ours():
        pv = Previewer(run, "side", (w, h), colouring(run, entries, "speed"))
        write_png(pv.render(run.read(entries[0])), __import__("pathlib").Path("/tmp/_pv.png"))

    def ours_reused(pv=Previewer(run, "side", (w, h), colouring(run, entries, "speed"))):
        write_png(pv.render(run.read(entries[0])), __import__("pathlib").Path("/tmp/_pv.png"))

    def scatter(three_d: bool):
        def draw():
            fig = plt.figure(figsize=(w / 100, h / 100), dpi=100)
            if three_d:
                ax = fig.add_subplot(projection="3d")
                ax.scatter(p[:, 0], p[:, 2], p[:, 1], c=speed, s=1, depthshade=True)
            else:
                ax = fig.add_subplot()
                ax.scatter(p[:, 0], p[:, 1], c=speed, s=1)
                ax.set_aspect("equal")
            buf = io.BytesIO()
            fig.savefig(buf, format="png")
            plt.close(fig)
        return draw

    ours()  # warm-up: imports, font cache
    for name, fn in (("pbf preview (new figure per frame)", ours),
                     ("pbf preview (figure reused, as pbf preview does)", ours_reused),
                     ("matplotlib 2D scatter, s=1", scatter(False)),
                     ("matplotlib 3D scatter (mplot3d), s=1", scatter(True))):
        print(f"{name:52s} {timed(fn, a.repeat):7.3f} s")


if __name__ == "__main__":
    main()
