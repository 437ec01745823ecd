"""The farm commands: `pbf submit`, `pbf sweep`, `pbf status` (registered in commands/__init__.py)."""

from __future__ import annotations

import json
import shlex
from pathlib import Path

import click

from ..errors import BadInput
from .common import load_scene_arg


@click.command()
@click.argument("scenes", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--out-root", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="One output folder per scene is made here, named after the scene file.")
@click.option("--chunk", type=click.IntRange(min=1), default=50, show_default=True,
              help="Frames simulated per Slurm job; the chunks of a scene run one after the "
                   "other (afterok), each from the previous one's checkpoint.")
@click.option("--partition", default=None, help="Slurm partition (sbatch --partition).")
@click.option("--time", "time_limit", default=None, metavar="HH:MM:SS",
              help="Time limit per chunk (sbatch --time).")
@click.option("--cpus", type=click.IntRange(min=1), default=None,
              help="CPUs per chunk (sbatch --cpus-per-task, pbf run --threads).")
@click.option("--mem", default=None, metavar="SIZE", help="Memory per chunk (sbatch --mem), "
              "e.g. 4G; pbf's memory check reads the job's cgroup limit.")
@click.option("--dry-run", is_flag=True, help="Print the sbatch scripts; submit nothing.")
@click.option("--json", "as_json", is_flag=True, help="Print the job ids as JSON.")
@click.option("--pbf", "pbf_cmd", default=None, metavar="COMMAND",
              help="The pbf command the jobs run [default: this interpreter's pbf].")
def submit(scenes, out_root, chunk, partition, time_limit, cpus, mem, dry_run, as_json, pbf_cmd):
    """Submit SCENES to Slurm, each as a chain of jobs of --chunk frames.

    Each chunk runs `pbf run SCENE --out OUT_ROOT/NAME --frames A:B --resume` and depends on the
    chunk before it; scenes run in parallel. Jobs are --requeue'able: a preempted or requeued
    chunk checkpoints on SIGTERM and resumes when it runs again. Exit 2 when a scene is bad or
    sbatch is missing or refuses a job (the jobs already submitted are cancelled).
    """
    from ..farm.submit import SubmitError, default_pbf, plan_scene
    from ..farm.submit import submit as do_submit
    from ..io.manifest import MANIFEST, Manifest

    if out_root.exists() and not out_root.is_dir():
        raise BadInput(f"--out-root {out_root}: is a file, expected a folder")
    options = {"partition": partition, "time": time_limit, "cpus": cpus, "mem": mem}
    pbf = shlex.split(pbf_cmd) if pbf_cmd else default_pbf()
    plans, seen = [], {}
    for path in scenes:
        sc = load_scene_arg(str(path))
        out = out_root / path.stem
        if out.resolve() in seen:
            raise BadInput(f"{path}: its output folder {out} is also {seen[out.resolve()]}'s; "
                           f"rename one of the scene files")
        seen[out.resolve()] = path
        if (out / MANIFEST).exists():  # refuse now what `pbf run --resume` would refuse later
            try:
                held = Manifest.load(out / MANIFEST).get("scene_sha256")
            except (OSError, ValueError):
                held = None
            if held != sc.physics_hash():
                raise BadInput(f"{path}: {out} holds a run of a different scene (or an "
                               f"unreadable manifest); use another --out-root")
        plans.append(plan_scene(path, out, sc.scene.frames, chunk, pbf, options))
    if dry_run:
        for plan in plans:
            for c in plan.chunks:
                dep = "" if c.index == 1 else f" --dependency=afterok:<job of chunk {c.index - 1}>"
                click.echo(f"# sbatch --parsable{dep} <<'EOF'")
                click.echo(c.script, nl=False)
                click.echo("# EOF")
        return
    try:
        do_submit(plans)
    except SubmitError as e:
        raise BadInput(str(e)) from None
    except OSError as e:
        raise BadInput(f"--out-root {out_root}: {e.strerror or e}") from None
    if as_json:
        click.echo(json.dumps({"scenes": [
            {"scene": str(p.scene), "out": str(p.out), "frames": p.frames,
             "jobs": [{"chunk": c.index, "frames": [c.first, c.last], "job_id": c.job_id}
                      for c in p.chunks]} for p in plans]}, indent=1))
        return
    for p in plans:
        click.echo(f"{p.scene.name} -> {p.out}: {len(p.chunks)} chunks, jobs "
                   f"{' '.join(c.job_id for c in p.chunks)}")


@click.command()
@click.argument("base", type=click.Path(path_type=Path))
@click.option("--set", "sets", multiple=True, required=True, metavar="KEY=V1,V2,...",
              help="A scene key and its values (repeat it: the sweep is the cartesian product).")
@click.option("--out-dir", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Folder for the generated scene files.")
def sweep(base, sets, out_dir):
    """Write one validated scene file per combination of the --set values.

    The files are named after the base scene and their values (e.g.
    base__iterations-2__spacing-0.02.toml; scene.name is set to the same) and printed one per
    line, ready for `pbf submit`. Every scene is checked like `pbf validate`; an unknown key or a
    value of the wrong type is refused (exit 2) and nothing is written.
    """
    from ..errors import SceneError
    from ..farm.sweep import SweepError, parse_set
    from ..farm.sweep import sweep as do_sweep
    from ..io.ply import write_atomic
    from ..sim.capacity import check_capacity

    if out_dir.exists() and not out_dir.is_dir():
        raise BadInput(f"--out-dir {out_dir}: is a file, expected a folder")
    try:
        scenes = do_sweep(base, [parse_set(s) for s in sets])
        for _, _, sc in scenes:
            check_capacity(sc)
    except (SweepError, SceneError) as e:
        raise BadInput(str(e)) from None
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        for name, text, _ in scenes:
            write_atomic(out_dir / name, text.encode("utf-8"))
    except OSError as e:
        raise BadInput(f"--out-dir {out_dir}: {e.strerror or e}") from None
    for name, _, _ in scenes:
        click.echo(out_dir / name)


@click.command()
@click.argument("folders", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--table", is_flag=True,
              help="One row per folder: simulation wall time, ms per frame and the solver's "
                   "mean error (a speed-against-error table for a sweep).")
@click.option("--json", "as_json", is_flag=True, help="Everything as JSON.")
def status(folders, table, as_json):
    """Show what each output folder holds, read from the folder (not from Slurm).

    Frames done of the total, the newest checkpoint, whether the manifest verifies, and for a
    submitted scene each chunk's outcome (done, not run, or its exit code and one-line error).

    Exit codes, for a farm script to branch on: 0 every folder is done (all frames, verified);
    1 a folder failed (a chunk or job exited with an error, or a frame does not match its
    checksum); 3 none failed but frames are missing (not started, running, or stopped);
    2 bad input.
    """
    from ..farm.status import exit_code, folder_status, status_lines, table_lines

    for f in folders:
        if not f.is_dir():
            raise BadInput(f"{f}: no such output folder")
    statuses = [folder_status(f) for f in folders]
    if as_json:
        click.echo(json.dumps([{**{k: v for k, v in vars(s).items() if k != "folder"},
                                "folder": str(s.folder), "state": s.state} for s in statuses],
                              indent=1))
    elif table:
        for line in table_lines(statuses):
            click.echo(line)
    else:
        for s in statuses:
            for line in status_lines(s):
                click.echo(line)
    code = exit_code(statuses)
    if code:
        click.get_current_context().exit(code)
