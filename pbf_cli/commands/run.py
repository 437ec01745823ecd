"""`pbf run`, `pbf validate`, `pbf verify`, `pbf checksum`: a scene in, frames out, and checked."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from ..errors import BadInput, RunFailed
from .common import load_scene_arg, start_backend


@click.command()
@click.argument("scene", type=click.Path(path_type=str))
@click.option("--out", "out", required=True, type=click.Path(path_type=Path),
              help="Folder for frame_NNNN.ply and manifest.json.")
@click.option("--frames", "frames", metavar="N|A:B", default=None,
              help="N: frames 0..N, overriding scene.frames (frame 0 is the initial state). "
                   "A:B: write only frames A..B (a farm chunk), simulated from the start or from "
                   "a checkpoint; A: runs to scene.frames.")
@click.option("--arch", type=click.Choice(["cpu", "gpu"]), default="cpu", show_default=True,
              help="Taichi backend; gpu fails (exit 2) where there is none.")
@click.option("--threads", type=click.IntRange(min=1), default=None,
              help="CPU threads (default: all cores); the frames are the same for any count.")
@click.option("--overwrite", is_flag=True, help="Replace frames already in --out.")
@click.option("--resume", is_flag=True,
              help="Continue the run in --out from its newest checkpoint, re-creating any frame "
                   "after it; start from the beginning if there is none; do nothing if every "
                   "frame is there. The scene must not have changed (exit 2).")
@click.option("--log-format", type=click.Choice(["text", "json"]), default="text",
              show_default=True,
              help="json: one JSON object per line on stderr (frame, time, wall seconds, "
                   "density, ETA; checkpoints; errors) for farm log parsers.")
@click.option("--quiet", "-q", is_flag=True, help="No progress and no closing line.")
@click.option("--verbose", "-v", is_flag=True, help="Show Taichi's banner and logs on stderr.")
@click.option("--preview-every", type=click.IntRange(min=1), default=None, metavar="N",
              help="Also draw every Nth frame as DIR/preview/frame_NNNN.png as it is written "
                   "(listed in the manifest; needs the 'plot' extra).")
def run(scene, out, frames, arch, threads, overwrite, resume, log_format, quiet, verbose,
        preview_every):
    """Simulate SCENE and write one PLY point cloud per frame into --out.

    Exit codes: 0 ok (or nothing left to do), 1 runtime failure (blow-up, disk full, unwritable
    folder), 2 bad input (scene, options, a folder in use or holding another scene),
    130 / 143 interrupted by SIGINT / SIGTERM after writing a checkpoint.
    """
    from ..io.joblog import JsonLog

    log = JsonLog(frames=not quiet) if log_format == "json" else None
    try:
        _run(scene, out, frames, arch, threads, overwrite, resume, log, quiet, verbose,
             preview_every)
    except click.ClickException as e:
        if log is None:
            raise
        log.event({"event": "error", "exit_code": e.exit_code, "message": e.format_message()})
        click.get_current_context().exit(e.exit_code)
    except Exception as e:  # noqa: BLE001 - Taichi or a bug: still one JSON object per line
        if log is None:
            raise
        first = (str(e).strip().splitlines() or [""])[0]
        log.event({"event": "error", "exit_code": 1,
                   "message": f"internal error ({type(e).__name__}): {first}"})
        click.get_current_context().exit(1)


def _run(scene, out, frames, arch, threads, overwrite, resume, log, quiet, verbose,
         preview_every=None):
    from ..errors import SceneError
    from ..io.joblog import text_event
    from ..io.output_folder import OutputError, OutputUnwritable
    from ..job import Job, frame_range
    from ..sim.capacity import check_capacity
    from ..sim.signals import JobInterrupted

    sc = load_scene_arg(scene)
    first = 0
    if frames is not None:
        try:
            first, last = frame_range(frames, sc.scene.frames)
        except ValueError as e:
            raise BadInput(f"--frames: {e}") from None
        sc = sc.with_frames(last)
    emit = log.event if log is not None else (None if quiet else text_event)
    from ..look.outputs import frame_outputs

    after_write = frame_outputs(sc, out, preview_every)
    try:
        layout, _ = check_capacity(sc)
        warnings = _preflight(sc, layout)
        job = Job(sc, out, layout, first=first, overwrite=overwrite, resume=resume,
                  on_event=emit, after_write=after_write).open()
    except OutputUnwritable as e:
        raise RunFailed(str(e)) from None
    except (SceneError, OutputError) as e:
        raise BadInput(str(e)) from None
    with job:
        if job.finished:
            if not quiet:
                click.echo(f"nothing to do: {out} already holds frames {job.first}..{job.last}")
            return
        for w in warnings:  # first on stderr, once the job is sure to run
            if emit is not None:
                emit({"event": "warning", "message": w})
        start_backend(arch, threads, verbose, warn=lambda m: emit and emit(
            {"event": "warning", "message": m}))

        from ..sim.runner import SimulationError

        start = job.plan.start.frame if job.plan.start is not None else 0
        report = log if log is not None else (None if quiet else _progress(job.last - start))
        try:
            result = job.run(report)
        except SimulationError as e:
            raise RunFailed(str(e)) from None
        except JobInterrupted as e:
            raise Interrupted(str(e), e.exit_code) from None
        except OSError as e:
            raise RunFailed(f"--out {out}: {e.strerror or e}") from None
        finally:
            if report is not None:
                report.close()
    if not quiet:
        rate = result.substeps / result.wall_seconds if result.wall_seconds > 0 else float("inf")
        what = f"{result.particles} particles"
        if result.flow is not None:
            f = result.flow
            what = (f"{f['present']} particles ({f['initial']} initial + {f['emitted']} emitted "
                    f"- {f['removed']} removed)")
        click.echo(f"wrote {result.frames_written} frames of {what} to "
                   f"{out} in {result.wall_seconds:.2f} s ({rate:.1f} substeps/s)")


def _preflight(sc, layout) -> list[str]:
    """`pbf validate`'s checks: a scene it would refuse is bad input; returns its warnings."""
    from ..sim.summary import preflight

    warnings, refusal = preflight(sc, layout)
    if refusal is not None:
        raise BadInput(refusal)
    return warnings


class Interrupted(click.ClickException):
    """SIGINT / SIGTERM: exit 130 / 143 (128 + the signal), like a shell."""

    def __init__(self, message: str, exit_code: int):
        super().__init__(message)
        self.exit_code = exit_code

    def show(self, file=None) -> None:
        click.echo(f"pbf: {self.format_message()}", err=True)


@click.command()
@click.argument("directory", type=click.Path(path_type=Path))
@click.option("--against", type=click.Path(path_type=Path), default=None,
              metavar="MANIFEST_OR_DIR",
              help="Compare frame by frame with another run (its folder or its manifest.json).")
@click.option("--tolerance", type=click.FloatRange(min=0.0), default=None, metavar="METRES",
              help="With --against: accept frames whose particles moved at most this far "
                   "(frames read back with trimesh) instead of requiring equal hashes.")
@click.option("--metrics", is_flag=True,
              help="With --against: compare each frame's physics (mass, centroid, kinetic "
                   "energy, mean and max compression, front) within documented tolerances "
                   "instead of bytes (GPU runs, another Taichi release).")
def verify(directory, against, tolerance, metrics):
    """Check a run folder against its manifest (or another run).

    Without --against: every listed frame exists and matches its SHA-256, none is missing or
    extra. Exit 0 all match, 1 a mismatch (one line per bad frame), 2 bad input.
    """
    from ..io.verify import VerifyError, compare_runs, verify_dir
    from ..io.verify_metrics import compare_metrics

    if (tolerance is not None or metrics) and against is None:
        raise BadInput(f"{'--metrics' if metrics else '--tolerance'} needs --against")
    try:
        report = (verify_dir(directory) if against is None
                  else compare_metrics(directory, against) if metrics
                  else compare_runs(directory, against, tolerance))
    except VerifyError as e:
        raise BadInput(str(e)) from None
    for line in report.problems:
        click.echo(line)
    click.echo(report.summary)
    if not report.ok:
        click.get_current_context().exit(1)


@click.command()
@click.argument("directory", type=click.Path(path_type=Path))
@click.option("--relative", is_flag=True,
              help="Bare file names (then run `sha256sum -c` inside the folder).")
def checksum(directory, relative):
    """Print the manifest's `sha256  file` lines, the format `sha256sum -c` reads."""
    from ..io.verify import VerifyError, checksum_lines

    try:
        lines = checksum_lines(directory, relative)
    except VerifyError as e:
        raise BadInput(str(e)) from None
    for line in lines:
        click.echo(line)


@click.command()
@click.argument("scene", type=click.Path(path_type=str))
def validate(scene):
    """Check SCENE without simulating and print a summary of what it would run."""
    from ..errors import SceneError
    from ..sim.capacity import check_capacity
    from ..sim.summary import describe

    sc = load_scene_arg(scene)
    try:
        layout, memory = check_capacity(sc)
    except SceneError as e:
        raise BadInput(str(e)) from None
    from ..sim.summary import preflight

    lines, warnings = describe(sc, layout, memory)
    for line in lines:
        click.echo(line)
    for w in warnings:
        click.echo(f"warning: {w}", err=True)
    refusal = preflight(sc, layout)[1]
    if refusal is not None:
        raise BadInput(f"pbf run would refuse this scene: {refusal}")


class _progress:
    """A bar with ETA on a terminal (stderr), one plain line per frame otherwise."""

    def __init__(self, frames: int):
        self.tty = sys.stderr.isatty()
        self.bar = None
        if self.tty and frames > 0:
            self.bar = click.progressbar(length=frames, label="simulating", file=sys.stderr,
                                         show_eta=True, show_pos=True)
            self.bar.__enter__()

    def __call__(self, r) -> None:
        s = r.stats
        if s.get("warning"):  # e.g. the emitters stopped at the particle budget
            click.echo(f"warning: frame {r.frame}: {s['warning']}", err=True)
        if self.bar is not None:
            self.bar.update(1)
            return
        click.echo(f"frame {r.frame}/{r.last_frame}  t={r.time:.3f} s  {r.wall_seconds:.2f} s  "
                   f"substeps {r.substeps}{' (redone)' if s.get('attempts', 1) > 1 else ''}  cfl {s['cfl']:.2f}  iterations {r.iterations:.1f}  "
                   f"error {s['solver_error']:.2e}  rho/rho0 mean "
                   f"{s['mean_density_ratio']:.4f} max {s['max_density_ratio']:.4f}"
                   + (f"  particles {s['particles']} (+{s['emitted']} -{s['removed']})"
                      if "particles" in s else ""), err=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.__exit__(None, None, None)
            self.bar = None


