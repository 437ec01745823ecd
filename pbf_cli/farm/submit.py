"""`pbf submit`: each scene's frames as a chain of Slurm jobs, one chunk of frames each.

A chunk runs `pbf run SCENE --out DIR --frames A:B --resume`; chunk k+1 depends on chunk k
(`--dependency=afterok`), so it starts from the checkpoint chunk k wrote at its last frame.
Scenes are independent chains and run in parallel. The job script `exec`s pbf, so the SIGTERM
Slurm sends on preemption or `scontrol requeue` reaches pbf itself, which finishes its frame,
writes a checkpoint and exits; `--requeue` puts the job back in the queue and the next run of the
same command resumes from that checkpoint (the lock names the Slurm job id, so a requeue onto
another node takes it over).
"""

from __future__ import annotations

import json
import shlex
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

PLAN = "pbf-submit.json"  # in each output folder: what was submitted, read by `pbf status`
LOGS = "slurm"  # each chunk's log: DIR/slurm/chunk_NN.log (JSON lines, appended on requeue)


class SubmitError(RuntimeError):
    """sbatch is missing or refused a job (exit code 2)."""


@dataclass
class Chunk:
    index: int  # 1-based
    first: int
    last: int
    script: str = ""
    job_id: str | None = None


@dataclass
class ScenePlan:
    scene: Path
    out: Path
    frames: int  # scene.frames: frames 0..frames
    chunks: list[Chunk] = field(default_factory=list)


def split_frames(frames: int, chunk: int) -> list[tuple[int, int]]:
    """Frames 0..frames in chunks that each simulate `chunk` frames: (0, c), (c+1, 2c), ...,
    (.., frames); the first chunk also writes frame 0, the initial state."""
    if chunk < 1:
        raise ValueError("--chunk: expected at least 1 frame per chunk")
    return [(0 if a == 0 else a + 1, min(a + chunk, frames)) for a in range(0, max(frames, 1),
                                                                            chunk)]


def log_name(index: int) -> str:
    return f"chunk_{index:02d}.log"


def job_script(plan: ScenePlan, chunk: Chunk, pbf: list[str], options: dict) -> str:
    n = len(plan.chunks)
    lines = ["#!/bin/bash",
             f"#SBATCH --job-name=pbf:{plan.out.name}:{chunk.index}/{n}",
             f"#SBATCH --output={plan.out / LOGS / log_name(chunk.index)}",
             "#SBATCH --open-mode=append",
             "#SBATCH --requeue",
             "#SBATCH --kill-on-invalid-dep=yes",
             f"#SBATCH --cpus-per-task={options.get('cpus') or 1}"]
    for key in ("partition", "time", "mem"):
        if options.get(key):
            lines.append(f"#SBATCH --{key}={options[key]}")
    cmd = [*pbf, "run", str(plan.scene), "--out", str(plan.out),
           "--frames", f"{chunk.first}:{chunk.last}", "--resume", "--log-format", "json"]
    if options.get("cpus"):
        cmd += ["--threads", str(options["cpus"])]
    lines += [f"# pbf chunk {chunk.index} of {n}: frames {chunk.first}..{chunk.last} of "
              f"{plan.scene.name}, continuing from the previous chunk's checkpoint.",
              "# exec: Slurm's SIGTERM (preemption, requeue, scancel) reaches pbf, which "
              "checkpoints and exits.",
              "exec " + " ".join(shlex.quote(c) for c in cmd), ""]
    return "\n".join(lines)


def plan_scene(scene: Path, out: Path, frames: int, chunk: int, pbf: list[str],
               options: dict) -> ScenePlan:
    plan = ScenePlan(scene.resolve(), out.resolve(), frames)
    plan.chunks = [Chunk(k + 1, a, b) for k, (a, b) in enumerate(split_frames(frames, chunk))]
    for c in plan.chunks:
        c.script = job_script(plan, c, pbf, options)
    return plan


def default_pbf() -> list[str]:
    """The pbf the jobs run: this one (same interpreter, same installation)."""
    return [sys.executable, "-m", "pbf_cli"]


def sbatch(script: str, dependency: str | None, sbatch_cmd: str = "sbatch") -> str:
    args = [sbatch_cmd, "--parsable"]
    if dependency:
        args.append(f"--dependency=afterok:{dependency}")
    try:
        p = subprocess.run(args, input=script, capture_output=True, text=True, timeout=120)
    except FileNotFoundError:
        raise SubmitError(f"{sbatch_cmd}: not found; pbf submit needs Slurm's sbatch on PATH "
                          f"(or use --dry-run to see the job scripts)") from None
    except subprocess.TimeoutExpired:
        raise SubmitError(f"{sbatch_cmd}: no answer from Slurm within 120 s") from None
    if p.returncode != 0:
        why = (p.stderr.strip().splitlines() or [f"exit code {p.returncode}"])[-1]
        raise SubmitError(f"sbatch refused the job: {why}")
    job_id = p.stdout.strip().split(";")[0]
    if not job_id.isdigit():
        raise SubmitError(f"sbatch printed {p.stdout.strip()[:80]!r}, expected a job id")
    return job_id


def submit(plans: list[ScenePlan], sbatch_cmd: str = "sbatch") -> None:
    """Submit every chunk of every plan, chained; writes each folder's plan file. On a refusal
    the jobs already submitted are cancelled again and SubmitError is raised."""
    submitted: list[str] = []
    made: list[Path] = []
    try:
        for plan in plans:
            for d in (plan.out.parent, plan.out, plan.out / LOGS):
                if not d.exists():
                    d.mkdir()
                    made.append(d)
            previous = None
            for c in plan.chunks:
                c.job_id = previous = sbatch(c.script, previous, sbatch_cmd)
                submitted.append(c.job_id)
            write_plan(plan)
    except SubmitError:
        if submitted:
            subprocess.run(["scancel", *submitted], capture_output=True)
        for d in reversed(made):  # leave no empty folders behind a refusal
            try:
                d.rmdir()
            except OSError:
                pass
        raise


def write_plan(plan: ScenePlan) -> None:
    from ..io.ply import write_atomic

    data = {"scene": str(plan.scene), "out": str(plan.out), "frames": plan.frames,
            "submitted": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "chunks": [{"index": c.index, "first": c.first, "last": c.last, "job_id": c.job_id,
                        "log": f"{LOGS}/{log_name(c.index)}"} for c in plan.chunks]}
    write_atomic(plan.out / PLAN, (json.dumps(data, indent=1) + "\n").encode())


def read_plan(out: Path) -> dict | None:
    try:
        data = json.loads((Path(out) / PLAN).read_text())
    except (OSError, ValueError, RecursionError):
        return None
    return data if isinstance(data, dict) and isinstance(data.get("chunks"), list) else None
