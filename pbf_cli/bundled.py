"""The bundled example scenes: configs/ in a clone, pbf_cli/scenes/ when installed (setup.py
copies configs/ there when it builds a wheel). `pbf scenes` lists and prints them, and every
command that takes a scene file also takes a bundled scene's name."""

from __future__ import annotations

from pathlib import Path

import click

_HERE = Path(__file__).resolve().parent


def scenes_dir() -> Path | None:
    for d in (_HERE / "scenes", _HERE.parent / "configs"):
        if d.is_dir() and any(d.glob("*.toml")):
            return d
    return None


def bundled_scenes() -> dict[str, Path]:
    """name -> path of each bundled scene (the TOML files at the top of the folder)."""
    d = scenes_dir()
    return {p.stem: p for p in sorted(d.glob("*.toml"))} if d is not None else {}


def resolve_scene(arg: str) -> str:
    """A scene argument: an existing path stays as it is; otherwise a bundled scene's name
    (with or without .toml, or as configs/NAME.toml from a clone's README) is its path."""
    if Path(arg).exists():
        return arg
    name = Path(arg).name
    name = name[:-5] if name.endswith(".toml") else name
    found = bundled_scenes().get(name)
    if found is not None and (Path(arg).parent in (Path("."), Path("configs"))):
        return str(found)
    return arg


def _describe(path: Path) -> str:
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.startswith("#"):
            return line.lstrip("# ").strip()
    return ""


@click.command()
@click.argument("name", required=False)
def scenes(name):
    """List the bundled example scenes, or print scene NAME's TOML (pbf scenes NAME > my.toml).

    Any command taking a SCENE file also takes a bundled scene's name: pbf run paper_3d --out f/.
    """
    from .cli import BadInput

    found = bundled_scenes()
    if name is None:
        if not found:
            raise click.ClickException("no bundled scenes found (a broken installation?)")
        width = max(len(n) for n in found)
        for n, p in found.items():
            click.echo(f"{n:{width}s}  {_describe(p)}")
        return
    key = name[:-5] if name.endswith(".toml") else name
    if key not in found:
        raise BadInput(f"{name}: not a bundled scene; expected one of {', '.join(found)}")
    click.echo(found[key].read_text(encoding="utf-8"), nl=False)
