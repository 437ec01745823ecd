"""What `pbf run` writes beside each frame (surface meshes, previews), and the optional extras
those need: a missing extra is refused in one line (exit 2) before anything is simulated."""

from __future__ import annotations

import importlib
from pathlib import Path

from ..errors import BadInput

EXTRAS = {"plot": ("matplotlib", "PIL"), "surface": ("pysplashsurf",)}


def require(extra: str, what: str) -> None:
    """Exit 2 with one line naming the extra when one of its modules is missing."""
    for module in EXTRAS[extra]:
        try:
            importlib.import_module(module)
        except ImportError:
            raise BadInput(f"{what} needs the optional '{extra}' extra ({module} is not "
                           f"installed): pip install 'pbf[{extra}]'") from None


def frame_outputs(scene, out: Path, preview_every: int | None):
    """What `pbf run` writes beside each frame (surfaces, previews), as one Job.after_write hook, or
    None; a missing extra is refused here, before anything is simulated."""
    hooks = []
    if scene.output.surface is not None:
        require("surface", f"{scene.source}: output.surface")
        from .surface import RunSurfaces

        hooks.append(RunSurfaces(out, scene.output.surface))
    if preview_every:
        require("plot", "pbf run --preview-every")
        from .preview import RunPreviews

        hooks.append(RunPreviews(out, preview_every))
    if not hooks:
        return None

    def after_write(entry: dict, header: dict) -> dict:
        extra: dict = {}
        for hook in hooks:
            extra.update(hook(entry, header))
        return extra

    return after_write
