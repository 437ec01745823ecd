"""What a chunked run through Slurm adds against one `pbf run` of the same scene (issue 11).

Starts the one-host test cluster (tests/slurm_cluster.py; root, slurm-wlm and munge needed),
then, --repeat times: one `pbf run SCENE --threads 1` (wall time of the process), and
`pbf submit SCENE --chunk N --cpus 1` timed from the submission until the last chunk has
COMPLETED; both outputs must be byte-identical. Prints each pair and the medians.

    .venv/bin/python benchmarks/slurm_overhead.py [--scene configs/dam_break_2d.toml]
        [--chunk 30] [--repeat 2]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

from slurm_cluster import SlurmCluster  # noqa: E402

PBF = [sys.executable, "-m", "pbf_cli"]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scene", default=str(ROOT / "configs" / "dam_break_2d.toml"))
    ap.add_argument("--chunk", type=int, default=30)
    ap.add_argument("--repeat", type=int, default=2)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="pbf-overhead-") as tmp, SlurmCluster(
            Path(tmp) / "slurm") as cluster:
        tmp = Path(tmp)
        single, chunked = [], []
        for k in range(a.repeat):
            out = tmp / f"single{k}"
            t0 = time.perf_counter()
            subprocess.run([*PBF, "run", a.scene, "--out", str(out), "--threads", "1",
                            "--quiet"], check=True, env=cluster.env)
            single.append(time.perf_counter() - t0)
            root = tmp / f"farm{k}"
            t0 = time.perf_counter()
            p = subprocess.run([*PBF, "submit", a.scene, "--out-root", str(root), "--chunk",
                                str(a.chunk), "--cpus", "1", "--json"], check=True,
                               env=cluster.env, capture_output=True, text=True)
            jobs = [j["job_id"] for s in json.loads(p.stdout)["scenes"] for j in s["jobs"]]
            states = cluster.wait_jobs_gone(jobs, timeout=3600)
            chunked.append(time.perf_counter() - t0)
            assert set(states.values()) == {"COMPLETED"}, states
            farm_out = root / Path(a.scene).stem
            same = subprocess.run([*PBF, "verify", str(farm_out), "--against", str(out)],
                                  capture_output=True, text=True)
            print(f"run {k + 1}: single pbf run {single[-1]:.1f} s, {len(jobs)} chunks through "
                  f"Slurm {chunked[-1]:.1f} s (+{chunked[-1] - single[-1]:.1f} s); "
                  f"{same.stdout.strip().splitlines()[-1]}", flush=True)
        ms, mc = statistics.median(single), statistics.median(chunked)
        n = len(jobs)
        print(f"median: single {ms:.1f} s, chunked {mc:.1f} s: Slurm and chunking add "
              f"{mc - ms:.1f} s ({(mc - ms) / n:.1f} s per chunk, {100 * (mc / ms - 1):.0f} %)")


if __name__ == "__main__":
    main()
