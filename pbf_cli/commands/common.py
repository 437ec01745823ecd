"""What every command shares: a scene argument loaded (a path or a bundled scene's name, its
mistakes as BadInput), and Taichi started (once, after the input is validated)."""

from __future__ import annotations

import click

from ..errors import BadInput, SceneError


def load_scene_arg(path: str):
    """The Scene a command's SCENE argument names; BadInput (exit 2) with its one line."""
    from ..scene.bundled import resolve_scene
    from ..scene.parse import load_scene

    try:
        return load_scene(resolve_scene(path))
    except SceneError as e:
        raise BadInput(str(e)) from None


def start_backend(arch: str, threads: int | None, verbose: bool, warn=None) -> None:
    """Taichi, once the input is valid; a thread count past the machine's CPUs is clamped to
    them with one warning line (`warn`, default stderr), since more cannot change a frame."""
    from ..sim.backend import BackendError, init_taichi, usable_threads

    if threads is not None:
        threads, message = usable_threads(threads)
        if message is not None:
            (warn or (lambda m: click.echo(f"warning: {m}", err=True)))(message)
    try:
        init_taichi(arch, threads, verbose)
    except BackendError as e:
        raise BadInput(str(e)) from None
