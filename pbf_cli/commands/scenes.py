"""`pbf scenes`: list the bundled scenes, print one, or copy one with the files it refers to."""

from __future__ import annotations

from pathlib import Path

import click

from ..errors import BadInput


@click.command()
@click.argument("name", required=False)
@click.option("--copy", "copy_to", type=click.Path(file_okay=False, path_type=Path), default=None,
              metavar="DIR",
              help="Write NAME.toml and the mesh files it refers to into DIR (relative paths "
                   "kept), instead of printing it.")
def scenes(name, copy_to):
    """List the bundled example scenes, or print scene NAME's TOML (pbf scenes NAME > my.toml).

    Printed, a scene's mesh paths are absolute (the installed files), so the copy runs from any
    folder; --copy DIR writes the scene with its meshes beside it instead. Any command taking a
    SCENE file also takes a bundled scene's name: pbf run paper_3d --out f/.
    """
    from ..scene.bundled import bundled_scenes, copy_scene, describe_scene, printable_scene

    found = bundled_scenes()
    if name is None:
        if copy_to is not None:
            raise BadInput("--copy needs a scene NAME")
        if not found:
            raise click.ClickException("no bundled scenes found (a broken installation?)")
        width = max(len(n) for n in found)
        for n, p in found.items():
            click.echo(f"{n:{width}s}  {describe_scene(p)}")
        return
    key = name[:-5] if name.endswith(".toml") else name
    if key not in found:
        raise BadInput(f"{name}: not a bundled scene; expected one of {', '.join(found)}")
    if copy_to is None:
        click.echo(printable_scene(found[key]), nl=False)
        return
    try:
        written = copy_scene(found[key], copy_to)
    except FileExistsError as e:
        raise BadInput(f"--copy {copy_to}: {e.filename} exists (remove it or pick another "
                       f"folder)") from None
    except OSError as e:
        raise click.ClickException(f"--copy {copy_to}: {e.strerror or e}") from None
    for path in written:
        click.echo(f"wrote {path}")
