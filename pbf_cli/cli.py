"""The `pbf` command: parse, load the scene, call the library, map errors to exit codes.

Exit codes: 0 ok, 1 runtime failure (blow-up, disk full), 2 bad input. Taichi is imported only
by the commands that simulate, so `pbf --help` and `pbf validate` stay fast.
"""

from __future__ import annotations

import sys
from pathlib import Path

import click

from . import __version__


class BadInput(click.ClickException):
    exit_code = 2


class RunFailed(click.ClickException):
    exit_code = 1


def _load(path: str):
    from .scene import SceneError, load_scene

    try:
        return load_scene(path)
    except SceneError as e:
        raise BadInput(str(e)) from None


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="pbf")
def main() -> None:
    """Batch simulator of liquids by Position Based Fluids: TOML scene in, PLY frames out."""


@main.command()
@click.argument("scene", type=click.Path(dir_okay=False, path_type=str))
@click.option("--out", "out", required=True, type=click.Path(path_type=Path),
              help="Folder for frame_NNNN.ply and manifest.json.")
@click.option("--frames", type=click.IntRange(min=0), default=None,
              help="Frames after the initial one (overrides scene.frames).")
@click.option("--arch", type=click.Choice(["cpu", "gpu"]), default="cpu", show_default=True,
              help="Taichi backend; gpu fails (exit 2) where there is none.")
@click.option("--threads", type=click.IntRange(min=1), default=None,
              help="CPU threads (default: all cores).")
@click.option("--overwrite", is_flag=True, help="Replace frames already in --out.")
@click.option("--quiet", "-q", is_flag=True, help="No progress and no closing line.")
@click.option("--verbose", "-v", is_flag=True, help="Show Taichi's banner and logs on stderr.")
def run(scene, out, frames, arch, threads, overwrite, quiet, verbose):
    """Simulate SCENE and write one PLY point cloud per frame into --out."""
    from .job import OutputError, check_capacity, prepare_output
    from .scene import SceneError

    sc = _load(scene)
    if frames is not None:
        sc = sc.with_frames(frames)
    try:
        layout, _ = check_capacity(sc)
        prepare_output(out, overwrite)
    except (SceneError, OutputError) as e:
        raise BadInput(str(e)) from None
    _start_backend(arch, threads, verbose)

    from .job import run_job
    from .runner import SimulationError

    report = None if quiet else _progress(sc.scene.frames)
    try:
        result = run_job(sc, out, layout, report)
    except SimulationError as e:
        raise RunFailed(str(e)) from None
    except OSError as e:
        raise RunFailed(f"--out {out}: {e.strerror or e}") from None
    finally:
        if report is not None:
            report.close()
    if not quiet:
        rate = result.substeps / result.wall_seconds if result.wall_seconds > 0 else float("inf")
        click.echo(f"wrote {result.frames_written} frames of {result.particles} particles to "
                   f"{out} in {result.wall_seconds:.2f} s ({rate:.1f} substeps/s)")


@main.command()
@click.argument("scene", type=click.Path(dir_okay=False, path_type=str))
def validate(scene):
    """Check SCENE without simulating and print a summary of what it would run."""
    from .job import check_capacity
    from .scene import SceneError
    from .summary import describe

    sc = _load(scene)
    try:
        layout, memory = check_capacity(sc)
    except SceneError as e:
        raise BadInput(str(e)) from None
    lines, warnings = describe(sc, layout, memory)
    for line in lines:
        click.echo(line)
    for w in warnings:
        click.echo(f"warning: {w}", err=True)


def _start_backend(arch: str, threads: int | None, verbose: bool) -> None:
    from .backend import BackendError, init_taichi

    try:
        init_taichi(arch, threads, verbose)
    except BackendError as e:
        raise BadInput(str(e)) from None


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
        if self.bar is not None:
            self.bar.update(1)
            return
        s = r.stats
        click.echo(f"frame {r.frame}/{r.last_frame}  t={r.time:.3f} s  {r.wall_seconds:.2f} s  "
                   f"substeps {r.substeps}  iterations {r.iterations:.1f}  rho/rho0 mean "
                   f"{s['mean_density_ratio']:.4f} max {s['max_density_ratio']:.4f}", err=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.__exit__(None, None, None)
            self.bar = None
