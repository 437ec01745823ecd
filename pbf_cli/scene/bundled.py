"""The bundled example scenes: configs/ in a clone, pbf_cli/scenes/ when installed (setup.py
copies configs/ there when it builds a wheel). `pbf scenes` lists and prints them, and every
command that takes a scene file also takes a bundled scene's name."""

from __future__ import annotations

import errno
import re
import shutil
from pathlib import Path

_HERE = Path(__file__).resolve().parents[1]  # the package: pbf_cli/scenes/ when installed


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


def describe_scene(path: Path) -> str:
    """A bundled scene's one-line description: its first comment line."""
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.startswith("#"):
            return line.lstrip("# ").strip()
    return ""


_MESH_LINE = re.compile(r'^(\s*mesh\s*=\s*)"([^"]+)"', re.MULTILINE)


def mesh_references(path: Path) -> list[str]:
    """The relative mesh paths a bundled scene's `mesh = "..."` lines name."""
    return [m.group(2) for m in _MESH_LINE.finditer(path.read_text(encoding="utf-8"))
            if not Path(m.group(2)).is_absolute()]


def printable_scene(path: Path) -> str:
    """The scene's text with each relative mesh path made absolute, so that a copy printed to
    another folder (`pbf scenes fill_3d > my.toml`) still finds its meshes."""
    here = path.resolve().parent

    def absolute(m: re.Match) -> str:
        ref = Path(m.group(2))
        return m.group(0) if ref.is_absolute() else f'{m.group(1)}"{(here / ref).as_posix()}"'

    return _MESH_LINE.sub(absolute, path.read_text(encoding="utf-8"))


def copy_scene(path: Path, folder: Path) -> list[Path]:
    """Write the scene and the meshes it refers to into `folder`, keeping the relative paths.
    Refuses (FileExistsError) to replace a file; writes nothing when one is in the way."""
    here = path.resolve().parent
    pairs = [(path, folder / path.name)] + [(here / ref, folder / ref)
                                            for ref in mesh_references(path)]
    for _, dest in pairs:
        if dest.exists():
            raise FileExistsError(errno.EEXIST, "exists", str(dest))
    for src, dest in pairs:
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, dest)
    return [dest for _, dest in pairs]
