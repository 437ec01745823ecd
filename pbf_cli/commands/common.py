"""What every command shares: a scene argument loaded (a path or a bundled scene's name, its
mistakes as BadInput), and Taichi started (once, after the input is validated)."""

from __future__ import annotations

from ..errors import BadInput, SceneError


def load_scene_arg(path: str):
    """The Scene a command's SCENE argument names; BadInput (exit 2) with its one line."""
    from ..scene.bundled import resolve_scene
    from ..scene.parse import load_scene

    try:
        return load_scene(resolve_scene(path))
    except SceneError as e:
        raise BadInput(str(e)) from None


def start_backend(arch: str, threads: int | None, verbose: bool) -> None:
    from ..sim.backend import BackendError, init_taichi

    try:
        init_taichi(arch, threads, verbose)
    except BackendError as e:
        raise BadInput(str(e)) from None
