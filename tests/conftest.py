"""Shared fixtures: Taichi is initialised per test that needs it, on the CPU, quietly."""

import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def taichi_cpu():
    from pbf_cli.sim.backend import init_taichi

    init_taichi("cpu", threads=None)
    yield


@pytest.fixture
def write_scene(tmp_path):
    """write_scene(text) -> path of a scene file holding the dedented text."""

    def write(text: str, name: str = "scene.toml") -> Path:
        p = tmp_path / name
        p.write_text(textwrap.dedent(text))
        return p

    return write
