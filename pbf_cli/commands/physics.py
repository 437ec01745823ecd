"""`pbf validate-physics` (experiments: Martin & Moyce, a resting tank) and `pbf probe` (water
depth over floor points, from a run's frames); the work is in measure/."""

from __future__ import annotations

import json
import math
from pathlib import Path

import click

from ..errors import BadInput
from .common import start_backend


@click.command("validate-physics")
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
    from ..measure.tank import TankSetup, run_tank, tank_lines
    from ..measure.validation import DamBreakSetup, run_dambreak, summary_lines, write_outputs
    from ..scene.schema import DEFAULT_DENSITY_ERROR

    dim = int(dim)
    if out.exists() and not out.is_dir():
        raise BadInput(f"--out {out}: is a file, expected a folder")
    if case == "tank":
        start_backend("cpu", threads, False)
        for n in resolutions or (20,):
            # The option's default is the scene default: then the tank has no [solver] keys.
            target = None if max_density_error == DEFAULT_DENSITY_ERROR else max_density_error
            r = run_tank(TankSetup(dim=dim, resolution=n, max_density_error=target))
            for line in tank_lines(r):
                click.echo(line)
        return
    resolutions = resolutions or ((20, 40) if dim == 2 else (12,))
    start_backend("cpu", threads, False)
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


def _parse_at(value: str) -> tuple[float, ...]:
    try:
        p = tuple(float(v) for v in value.split(","))
    except ValueError:
        raise click.BadParameter(f"expected X,Z in metres, got {value!r}") from None
    if not all(math.isfinite(v) for v in p) or len(p) not in (1, 2):
        raise click.BadParameter(f"expected X,Z (3D) or X (2D) in metres, got {value!r}")
    return p


@click.command()
@click.argument("directory", type=click.Path(path_type=Path))
@click.option("--at", "at", multiple=True, required=True, metavar="X,Z",
              help="A probe point on the floor, metres (X alone in 2D); repeat for more.")
@click.option("--csv", "csv_path", type=click.Path(path_type=Path), default=None,
              help="CSV to write (default DIR/probe.csv): time, then one depth column per probe.")
@click.option("--png", "png_path", type=click.Path(path_type=Path), default=None,
              help="Plot to write (default DIR/probe.png; needs the `plot` extra).")
@click.option("--no-plot", is_flag=True, help="Write the CSV only.")
def probe(directory, at, csv_path, png_path, no_plot):
    """Water depth over floor points against time, from the frames of a run in DIRECTORY.

    The depth is the water volume over the point per unit area, smoothed over the kernel
    radius (a wave gauge's reading). Prints each probe's maximum and when the water first
    reached it (depth > 1 spacing)."""
    from ..measure.probe import plot_probes, probe_depths, probe_lines, write_probe_csv

    points = [_parse_at(a) for a in at]
    if not no_plot:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            raise BadInput("pbf probe --png needs matplotlib: pip install 'pbf[plot]' (or "
                           "pass --no-plot)") from None
    try:
        times, depths = probe_depths(directory, points)
    except ValueError as e:
        raise BadInput(str(e)) from None
    spacing = json.loads((Path(directory) / "manifest.json").read_text())["spacing"]
    names = [",".join(f"{v:g}" for v in p) for p in points]
    csv_path = csv_path or Path(directory) / "probe.csv"
    write_probe_csv(csv_path, times, depths, names)
    for line in probe_lines(times, depths, names, spacing):
        click.echo(line)
    click.echo(f"wrote {csv_path}")
    if not no_plot:
        png_path = png_path or Path(directory) / "probe.png"
        plot_probes(png_path, times, depths, names)
        click.echo(f"wrote {png_path}")
