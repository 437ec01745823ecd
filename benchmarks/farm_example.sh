#!/usr/bin/env bash
# The README's worked example: a 2 x 2 sweep of the 2D dam break submitted to Slurm in chunks of
# 30 frames, then its status and its speed-against-error table. Run it against a Slurm cluster,
# e.g. the one-host test cluster:
#   .venv/bin/python tests/slurm_cluster.py -- bash benchmarks/farm_example.sh /tmp/sweep
set -euo pipefail
cd "$(dirname "$0")/.."
PBF=.venv/bin/pbf
WORK=${1:-$(mktemp -d)}
set -x
$PBF sweep configs/dam_break_2d.toml --set solver.iterations=2,4 --set fluid.spacing=0.02,0.01 \
    --out-dir "$WORK/scenes"
$PBF submit "$WORK"/scenes/*.toml --out-root "$WORK/runs" --chunk 30 --cpus 1
{ set +x; } 2>/dev/null
while [ -n "$(squeue -h)" ]; do sleep 2; done
set -x
$PBF status "$WORK"/runs/*
$PBF status --table "$WORK"/runs/*
