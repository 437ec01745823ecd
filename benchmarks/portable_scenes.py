"""Every bundled scene's first frames natively and under emulated CPUs: are the bytes equal?

    .venv/bin/python benchmarks/portable_scenes.py [--frames 1] [--cpus Nehalem,Haswell]
        [--scenes paper_2d,...] [--jobs 2]

QEMU's user mode (Debian: apt-get install qemu-user) runs the whole pbf process under the
emulated CPU, so Taichi's LLVM compiles for it and NumPy and OpenBLAS pick its code paths. Each
run gets its own empty Taichi offline cache. Prints, per scene and CPU, "identical" or the first
frame that differs, and the wall time of each run (emulation is ~50x slower: the large scenes
take many minutes). The suite's tests/test_portable.py holds small scenes with every feature;
this is the check over the bundled scenes for docs/portability.md.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run(scene: str, cpu: str | None, frames: int, out: Path) -> tuple[list[str], float]:
    cache = Path(tempfile.mkdtemp(prefix="pbf-ti-cache-"))
    env = dict(os.environ, TI_OFFLINE_CACHE_FILE_PATH=str(cache),
               PYTHONPATH=os.pathsep.join([str(ROOT)] + [p for p in sys.path if p]))
    py = os.path.realpath(sys.executable)
    cmd = [py, "-m", "pbf_cli", "run", scene, "--out", str(out), "--frames", str(frames),
           "--threads", "1", "-q", "--overwrite"]
    if cpu:
        cmd = ["qemu-x86_64", "-cpu", cpu] + cmd
    t0 = time.perf_counter()
    try:
        r = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=ROOT)
    finally:
        shutil.rmtree(cache, ignore_errors=True)
    if r.returncode != 0:
        return [f"failed: {r.stderr.strip().splitlines()[-1:]}"], time.perf_counter() - t0
    c = subprocess.run([py, "-m", "pbf_cli", "checksum", str(out), "--relative"], env=env,
                       capture_output=True, text=True, check=True, cwd=ROOT)
    return c.stdout.splitlines(), time.perf_counter() - t0


def report(scene: str, cpus: list[str], done: dict) -> None:
    native, t_native = done[(scene, None)]
    for cpu in cpus:
        got, t = done[(scene, cpu)]
        if got == native:
            verdict = f"identical ({len(got)} frames)"
        else:
            bad = next((a for a, b in zip(got, native) if a != b), got[:1])
            verdict = f"DIFFERENT: {bad}"
        print(f"{scene:24s} -cpu {cpu:8s} {verdict}  (native {t_native:.0f} s, emulated "
              f"{t:.0f} s)", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1)
    ap.add_argument("--cpus", default="Nehalem,Haswell")
    ap.add_argument("--scenes", default=",".join(sorted(p.stem for p in (ROOT / "configs")
                                                         .glob("*.toml"))))
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="pbf-portable-"))
    cpus = args.cpus.split(",")
    jobs = [(s, c) for s in args.scenes.split(",") for c in [None] + cpus]
    done: dict = {}
    with ThreadPoolExecutor(args.jobs) as pool:
        futures = {pool.submit(run, s, c, args.frames, work / f"{s}-{c or 'native'}"): (s, c)
                   for s, c in jobs}
        for future in as_completed(futures):
            done[futures[future]] = future.result()
            scene = futures[future][0]
            if all((scene, c) in done for c in [None] + cpus):  # a scene's runs are all in
                report(scene, cpus, done)
    shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
