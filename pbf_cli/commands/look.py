"""`pbf preview`, `pbf plot`, `pbf surface`: look at a run folder without Houdini.

Thin click commands; the work is in look/ (preview.py, plot.py, surface.py). Only click is
imported here at module level, so `pbf --help` stays fast; an optional extra that is missing
is named in one line (exit 2).
"""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path

import click

from ..errors import BadInput, RunFailed
from ..look.outputs import require


@contextlib.contextmanager
def _look_errors():
    """LookError (bad input) -> exit 2 with its one line."""
    from ..look.run_folder import LookError

    try:
        yield
    except LookError as e:
        raise BadInput(str(e)) from None


class _Progress:
    """A bar on a terminal (stderr), one line per item otherwise."""

    def __init__(self, label: str, total: int):
        self.label, self.total, self.done = label, total, 0
        self.bar = None
        if sys.stderr.isatty() and total > 1:
            self.bar = click.progressbar(length=total, label=label, file=sys.stderr)
            self.bar.__enter__()

    def __call__(self, entry: dict) -> None:
        self.done += 1
        if self.bar is not None:
            self.bar.update(1)
        else:
            click.echo(f"{self.label} frame {entry['frame']} ({self.done}/{self.total})", err=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.__exit__(None, None, None)


frames_option = click.option(
    "--frames", "frames", metavar="A:B|LIST", default=None,
    help="Frames to use: A:B (inclusive; A: and :B too) or a comma list, e.g. 0,10,20 "
         "[default: every frame in the manifest].")
every_option = click.option("--every", type=click.IntRange(min=1), default=1, show_default=True,
                            help="Every Nth of the chosen frames.")


@click.command()
@click.argument("directory", type=click.Path(path_type=Path))
@frames_option
@every_option
@click.option("--color", "--colour", "color", type=click.Choice(["speed", "density", "id", "none"]),
              default="speed", show_default=True,
              help="Attribute the dots are coloured by (a colour bar in SI units).")
@click.option("--view", type=click.Choice(["side", "front", "top", "iso"]), default="side",
              show_default=True,
              help="side: x right, y up; front: -z right, y up (seen from +x); top: x right, "
                   "-z up (seen from above); iso: oblique from above. 2D runs: side only.")
@click.option("--size", default="1280x720", show_default=True, metavar="WxH",
              help="Image size in pixels.")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Folder for frame_NNNN.png [default: DIRECTORY/preview].")
@click.option("--sheet", is_flag=True, help="Also put the chosen frames on one contact sheet, "
                                            "OUT/sheet.png.")
@click.option("--gif", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Also write an animated GIF of the chosen frames to this file (played at "
                   "the simulated speed).")
@click.option("--no-png", is_flag=True, help="Write only the --sheet and/or --gif.")
def preview(directory, frames, every, color, view, size, out, sheet, gif, no_png):
    """Draw frames of the run in DIRECTORY as PNGs: particles as dots coloured by an attribute,
    the tank and the pusher, the simulated time. Needs the 'plot' extra."""

    require("plot", "pbf preview")
    if no_png and not sheet and gif is None:
        raise BadInput("--no-png: nothing left to write; add --sheet or --gif")
    with _look_errors():
        from ..look.preview import parse_size, preview_frames
        from ..look.run_folder import Run

        wh = parse_size(size)
        run = Run.open(directory)
        entries = run.select(frames, every)
        out = out or run.directory / "preview"
        if out.exists() and not out.is_dir():
            raise BadInput(f"--out {out}: is a file, expected a folder")
        progress = _Progress("preview", len(entries))
        try:
            paths = preview_frames(run, entries, out, view, wh, color, sheet, gif,
                                   pngs=not no_png, progress=progress)
        finally:
            progress.close()
    pngs = [p for p in paths if p.name.startswith("frame_")]
    if pngs:
        click.echo(f"wrote {len(pngs)} previews to {out}")
    for p in paths:
        if not p.name.startswith("frame_"):
            click.echo(f"wrote {p}")


@click.command()
@click.argument("directory", type=click.Path(path_type=Path))
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="PNG file to write [default: DIRECTORY/metrics.png].")
@click.option("--size", default="1600x900", show_default=True, metavar="WxH",
              help="Image size in pixels.")
def plot(directory, out, size):
    """Plot the run's per-frame metrics (compression, solver error, iterations, substeps, CFL,
    max speed, kinetic energy, wall time) against simulated time. Needs the 'plot' extra."""
    require("plot", "pbf plot")
    with _look_errors():
        from ..look.plot import plot_run
        from ..look.preview import parse_size
        from ..look.run_folder import Run

        wh = parse_size(size)
        run = Run.open(directory)
        path = plot_run(run, out or run.directory / "metrics.png", wh)
    click.echo(f"wrote {path}")


@click.command()
@click.argument("directory", type=click.Path(path_type=Path))
@frames_option
@every_option
@click.option("--smoothing-length", type=click.FloatRange(1.0, 8.0), default=None,
              help="SPH smoothing length in particle radii [default: the run's "
                   "output.surface, else 2.0].")
@click.option("--cube-size", type=click.FloatRange(0.25, 4.0), default=None,
              help="Marching-cubes cell in particle radii [default: the run's, else 0.75].")
@click.option("--iso", type=click.FloatRange(0.0, 2.0, min_open=True), default=None,
              help="Iso value of the fluid fraction [default: the run's, else 0.6].")
def surface(directory, frames, every, smoothing_length, cube_size, iso):
    """Write surface_NNNN.ply (a triangle mesh with vertex normals and the fluid velocity) beside
    frames of the 3D run in DIRECTORY, listed in its manifest. Needs the 'surface' extra."""
    import dataclasses

    require("surface", "pbf surface")
    with _look_errors():
        from ..look.run_folder import Run
        from ..look.surface import settings_of, surface_run

        run = Run.open(directory)
        base = settings_of(run)
        given = {k: v for k, v in (("smoothing_length", smoothing_length),
                                   ("cube_size", cube_size), ("iso", iso)) if v is not None}
        settings = dataclasses.replace(base, **given)
        entries = run.select(frames, every)
        progress = _Progress("surface", len(entries))
        try:
            done = surface_run(directory, frames, every, settings, progress)
        except OSError as e:

            raise RunFailed(f"{directory}: {e.strerror or e}") from None
        finally:
            progress.close()
    seconds = sum(e["surface_seconds"] for e in done)
    click.echo(f"wrote {len(done)} surfaces to {run.directory} in {seconds:.2f} s "
               f"({seconds / max(len(done), 1):.2f} s per frame)")
