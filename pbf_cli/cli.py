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
    from .bundled import resolve_scene
    from .scene import SceneError, load_scene

    try:
        return load_scene(resolve_scene(path))
    except SceneError as e:
        raise BadInput(str(e)) from None


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="pbf")
def main() -> None:
    """Batch simulator of liquids by Position Based Fluids: TOML scene in, PLY frames out."""


@main.command()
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
    from .joblog import JsonLog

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
    from .job import (Job, JobInterrupted, OutputError, OutputUnwritable, check_capacity,
                      frame_range)
    from .joblog import text_event
    from .scene import SceneError

    sc = _load(scene)
    first = 0
    if frames is not None:
        try:
            first, last = frame_range(frames, sc.scene.frames)
        except ValueError as e:
            raise BadInput(f"--frames: {e}") from None
        sc = sc.with_frames(last)
    emit = log.event if log is not None else (None if quiet else text_event)
    from .look.commands import frame_outputs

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
        _start_backend(arch, threads, verbose)

        from .runner import SimulationError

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
        click.echo(f"wrote {result.frames_written} frames of {result.particles} particles to "
                   f"{out} in {result.wall_seconds:.2f} s ({rate:.1f} substeps/s)")


def _preflight(sc, layout) -> list[str]:
    """`pbf validate`'s checks: a scene it would refuse is bad input; returns its warnings."""
    from .summary import preflight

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


@main.command()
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
    from .io.verify import VerifyError, compare_metrics, compare_runs, verify_dir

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


@main.command()
@click.argument("directory", type=click.Path(path_type=Path))
@click.option("--relative", is_flag=True,
              help="Bare file names (then run `sha256sum -c` inside the folder).")
def checksum(directory, relative):
    """Print the manifest's `sha256  file` lines, the format `sha256sum -c` reads."""
    from .io.verify import VerifyError, checksum_lines

    try:
        lines = checksum_lines(directory, relative)
    except VerifyError as e:
        raise BadInput(str(e)) from None
    for line in lines:
        click.echo(line)


@main.command()
@click.argument("scene", type=click.Path(path_type=str))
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
    from .summary import preflight

    lines, warnings = describe(sc, layout, memory)
    for line in lines:
        click.echo(line)
    for w in warnings:
        click.echo(f"warning: {w}", err=True)
    refusal = preflight(sc, layout)[1]
    if refusal is not None:
        raise BadInput(f"pbf run would refuse this scene: {refusal}")


@main.command("validate-physics")
@click.argument("case", type=click.Choice(["dambreak", "tank"]))
@click.option("--dim", type=click.Choice(["2", "3"]), default="2", show_default=True)
@click.option("--resolution", "resolutions", type=click.IntRange(min=4, max=400), multiple=True,
              help="Particles across the column width a (tank: across its depth); repeat it "
                   "to show convergence [default: 20 and 40 in 2D, 12 in 3D; tank 20].")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default="validation",
              show_default=True, help="Folder for dambreak.csv and dambreak.png.")
@click.option("--cfl", type=click.FloatRange(min=0.01, max=2.0), default=1.0, show_default=True,
              help="Time step as a fraction of spacing / (2 sqrt(2 g a)), the front speed: "
                   "the substeps' floor, and the solver's CFL bound (solver.cfl).")
@click.option("--max-density-error", type=click.FloatRange(min=1e-6, max=0.5), default=1e-3,
              show_default=True, help="Mean compression target of the solver.")
@click.option("--wall-friction", type=click.FloatRange(min=0.0, max=1.0), default=None,
              help="Skin-friction coefficient c_f of the walls ([solver.wall_friction]); "
                   "default: free-slip walls.")
@click.option("--threads", type=click.IntRange(min=1), default=None, help="CPU threads.")
def validate_physics(case, dim, resolutions, out, cfl, max_density_error, wall_friction, threads):
    """Run a physical validation case and compare with experiment.

    dambreak: Martin & Moyce (1952), a column of width a and height 2a released in a tank; the
    front Z = x/a against T = t sqrt(2g/a), with and without a release-time offset.

    tank: a block 20 particles deep filling a tank's width settles for 1 s in the default
    solver mode (no [solver] keys); its height must stay within 1 % and its interior mean
    compression within 0.5 % (printed only, nothing written). --dim 3 for the 3D tank.
    """
    from .scene import DEFAULT_DENSITY_ERROR
    from .validation import (DamBreakSetup, TankSetup, run_dambreak, run_tank, summary_lines,
                             tank_lines, write_outputs)

    dim = int(dim)
    if out.exists() and not out.is_dir():
        raise BadInput(f"--out {out}: is a file, expected a folder")
    if case == "tank":
        _start_backend("cpu", threads, False)
        for n in resolutions or (20,):
            # The option's default is the scene default: then the tank has no [solver] keys.
            target = None if max_density_error == DEFAULT_DENSITY_ERROR else max_density_error
            r = run_tank(TankSetup(dim=dim, resolution=n, max_density_error=target))
            for line in tank_lines(r):
                click.echo(line)
        return
    resolutions = resolutions or ((20, 40) if dim == 2 else (12,))
    _start_backend("cpu", threads, False)
    results = []
    for n in resolutions:
        setup = DamBreakSetup(dim=dim, resolution=n, cfl=cfl, max_density_error=max_density_error,
                              wall_friction=wall_friction)
        click.echo(f"simulating the {dim}D dam break at spacing a/{n} ...", err=True)
        results.append(run_dambreak(setup))
        for line in summary_lines(results[-1]):
            click.echo(line)
    for path in write_outputs(results, out, "dambreak" if dim == 2 else "dambreak_3d"):
        click.echo(f"wrote {path}")


@main.command()
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default="bench_out",
              show_default=True,
              help="Folder for headline.csv, scenes.csv, bench.csv and pareto.png.")
@click.option("--scene", "scenes", multiple=True, type=click.Path(dir_okay=False),
              help="Scene file or bundled scene name to time (repeatable) [default: "
                   "dam_break_3d and paper_2d].")
@click.option("--substeps", type=click.IntRange(min=1), default=100, show_default=True,
              help="Substeps timed per scene, after a warm-up frame (100 = 0.2 s of "
                   "dam_break_3d: its block falls 5 cm before it lands).")
@click.option("--scenes/--no-scenes", "do_scenes", default=True, help="Time the scenes.")
@click.option("--headline", default="dam_break_3d", show_default=True,
              help="Scene of the headline row (wall s per simulated s in the default mode: "
                   "0.1 % error target, CFL stepping); 'none' skips it.")
@click.option("--headline-seconds", type=click.FloatRange(min=0.04), default=1.0,
              show_default=True, help="Simulated seconds of the headline row.")
@click.option("--sweep/--no-sweep", "do_sweep", default=True, help="Run the speed/error sweep.")
@click.option("--dim", type=click.Choice(["2", "3"]), default="2", show_default=True,
              help="Dimension of the sweep's dam break.")
@click.option("--resolution", type=click.IntRange(min=4, max=400), default=16, show_default=True,
              help="Particles across the sweep's column width a.")
@click.option("--only", default=None,
              help="Comma-separated labels or knobs of the sweep to run, e.g. baseline,cfl=0.4.")
@click.option("--threads", type=click.IntRange(min=1), default=None, help="CPU threads.")
@click.option("--arch", type=click.Choice(["cpu", "gpu"]), default="cpu", show_default=True)
def bench(out, scenes, substeps, do_scenes, headline, headline_seconds, do_sweep, dim, resolution,
          only, threads, arch):
    """Speed against error: time the benchmark scenes and sweep the accuracy knobs."""
    from .bench import DEFAULT_SCENES, run_bench, select_configs, sweep_configs
    from .scene import SceneError

    if out.exists() and not out.is_dir():
        raise BadInput(f"--out {out}: is a file, expected a folder")
    try:
        configs = select_configs(sweep_configs(int(dim), resolution), only) if do_sweep else None
    except ValueError as e:
        raise BadInput(str(e)) from None
    headline = None if headline == "none" else headline
    for path in scenes + ((headline,) if headline else ()):
        _load(path)  # bad scene files fail before Taichi starts
    _start_backend(arch, threads, False)
    try:
        run_bench(out, list(scenes or DEFAULT_SCENES) if do_scenes else None, substeps, configs,
                  click.echo, headline, headline_seconds)
    except SceneError as e:
        raise BadInput(str(e)) from None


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
                   f"substeps {r.substeps}{' (redone)' if s.get('attempts', 1) > 1 else ''}  cfl {s['cfl']:.2f}  iterations {r.iterations:.1f}  "
                   f"error {s['solver_error']:.2e}  rho/rho0 mean "
                   f"{s['mean_density_ratio']:.4f} max {s['max_density_ratio']:.4f}", err=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.__exit__(None, None, None)
            self.bar = None


from .bundled import scenes  # noqa: E402  (registered last: they import BadInput)
from .look.commands import plot, preview, surface  # noqa: E402
from .probe import probe  # noqa: E402 - commands in their own modules
from .farm.commands import status, submit, sweep  # noqa: E402

for _command in (scenes, preview, plot, surface, probe, submit, sweep, status):
    main.add_command(_command)
