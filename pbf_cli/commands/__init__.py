"""The `pbf` command line: thin click commands, one module per group (run, scenes, look, farm,
bench, physics). Each parses its options, loads the scene, calls the library and maps errors to
exit codes: 0 ok, 1 runtime failure (blow-up, disk full), 2 bad input. Nothing imports this
package; the modules here import only downwards, and Taichi only inside the commands that
simulate, so `pbf --help` and `pbf validate` stay fast.
"""

from __future__ import annotations

import click

from .. import __version__
from . import bench, farm, look, physics, run, scenes


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="pbf")
def main() -> None:
    """Batch simulator of liquids by Position Based Fluids: TOML scene in, PLY frames out."""


for _command in (run.run, run.validate, run.verify, run.checksum, scenes.scenes, look.preview,
                 look.plot, look.surface, farm.submit, farm.sweep, farm.status, bench.bench,
                 physics.validate_physics, physics.probe):
    main.add_command(_command)
