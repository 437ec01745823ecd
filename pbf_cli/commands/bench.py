"""`pbf bench`: time the benchmark scenes and sweep the accuracy knobs (measure/bench.py)."""

from __future__ import annotations

from pathlib import Path

import click

from ..errors import BadInput
from .common import load_scene_arg, start_backend


@click.command()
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
    from ..errors import SceneError
    from ..measure.bench import DEFAULT_SCENES, run_bench, select_configs, sweep_configs

    if out.exists() and not out.is_dir():
        raise BadInput(f"--out {out}: is a file, expected a folder")
    try:
        configs = select_configs(sweep_configs(int(dim), resolution), only) if do_sweep else None
    except ValueError as e:
        raise BadInput(str(e)) from None
    headline = None if headline == "none" else headline
    for path in scenes + ((headline,) if headline else ()):
        load_scene_arg(path)  # bad scene files fail before Taichi starts
    start_backend(arch, threads, False)
    try:
        run_bench(out, list(scenes or DEFAULT_SCENES) if do_scenes else None, substeps, configs,
                  click.echo, headline, headline_seconds)
    except SceneError as e:
        raise BadInput(str(e)) from None
