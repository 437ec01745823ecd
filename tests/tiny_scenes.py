"""Small scenes shared by the issue-2 tests, as dicts, and a TOML writer for them.

Taichi bakes a scene's constants (particle count, kernel radius, grid size, switched-on terms)
into its kernels, so every distinct scene is a fresh compile. The tests therefore reuse these few
scenes: a test that needs "a tiny 3D tank" takes TINY_3D rather than inventing its own.
"""

from __future__ import annotations

import copy
import re
from typing import Any

from pbf_cli.farm.sweep import to_toml  # noqa: F401  (the one TOML writer, re-exported)

# 2D, 20 x 10 = 200 particles filling the tank's width, every optional term on, a pusher (x+)
# whose schedule starts at the wall, so that the initial state is the seeded lattice at rest.
TINY_2D: dict[str, Any] = {
    "scene": {"name": "tiny_2d", "dimension": 2, "frames": 3, "fps": 60, "seed": 0},
    "domain": {"min": [0.0, 0.0], "max": [0.4, 0.4]},
    "fluid": {"spacing": 0.02, "rest_density": 1000.0,
              "block": [{"min": [0.0, 0.0], "max": [0.4, 0.2]}]},
    "solver": {"substeps": 8, "iterations": 4, "gravity": [0.0, -9.81],
               "tensile": {"k": 0.1, "n": 4, "dq": 0.2}, "viscosity": {"c": 0.01},
               "vorticity": {"epsilon": 0.0002}},
    "pusher": {"wall": "x+", "keyframes": [[0.0, 0.4], [0.25, 0.3], [0.5, 0.4]], "repeat": True},
    "output": {"attributes": ["velocity", "density", "id"]},
}

# 3D, 10 x 6 x 10 = 600 particles filling the tank's width and depth, the same terms and pusher.
TINY_3D: dict[str, Any] = {
    "scene": {"name": "tiny_3d", "dimension": 3, "frames": 3, "fps": 60, "seed": 0},
    "domain": {"min": [0.0, 0.0, 0.0], "max": [0.3, 0.3, 0.3]},
    "fluid": {"spacing": 0.03, "rest_density": 1000.0,
              "block": [{"min": [0.0, 0.0, 0.0], "max": [0.3, 0.18, 0.3]}]},
    "solver": {"substeps": 8, "iterations": 4, "gravity": [0.0, -9.81, 0.0],
               "tensile": {"k": 0.1, "n": 4, "dq": 0.2}, "viscosity": {"c": 0.01},
               "vorticity": {"epsilon": 0.0002}},
    "pusher": {"wall": "x+", "keyframes": [[0.0, 0.3], [0.25, 0.24], [0.5, 0.3]], "repeat": True},
    "output": {"attributes": ["velocity", "density", "id"]},
}

# 2D, plain PBF (no optional term), 100 particles: either a shallow layer on the floor
# (PLAIN_2D) or, with the same constants and so the same compiled kernels, a 10 x 10 block
# hanging in mid-air (FALLING_2D).
PLAIN_2D: dict[str, Any] = {
    "scene": {"name": "plain_2d", "dimension": 2, "frames": 10, "fps": 60, "seed": 0},
    "domain": {"min": [0.0, 0.0], "max": [0.4, 0.5]},
    "fluid": {"spacing": 0.02, "rest_density": 1000.0,
              "block": [{"min": [0.0, 0.0], "max": [0.4, 0.1]}]},
    "solver": {"substeps": 8, "iterations": 4, "gravity": [0.0, -9.81]},
}
FALLING_2D = copy.deepcopy(PLAIN_2D)
FALLING_2D["fluid"]["block"] = [{"min": [0.1, 0.25], "max": [0.3, 0.45]}]


def scene(base: dict[str, Any], **changes: Any) -> dict[str, Any]:
    """A deep copy of `base` with dotted keys set, e.g. scene(TINY_2D, **{"scene.frames": 1})."""
    d = copy.deepcopy(base)
    for path, value in changes.items():
        set_key(d, path, value)
    return d


def _steps(path: str) -> list[str | int]:
    out: list[str | int] = []
    for part in path.split("."):
        m = re.fullmatch(r"([^\[\]]+)((?:\[\d+\])*)", part)
        assert m, path
        out.append(m.group(1))
        out.extend(int(i) for i in re.findall(r"\[(\d+)\]", m.group(2)))
    return out


def set_key(d: Any, path: str, value: Any) -> None:
    """Sets a dotted key path (`fluid.block[0].max`), creating tables on the way."""
    steps = _steps(path)
    for s in steps[:-1]:
        if isinstance(s, str) and s not in d:
            d[s] = {}
        d = d[s]
    d[steps[-1]] = value


def del_key(d: Any, path: str) -> None:
    steps = _steps(path)
    for s in steps[:-1]:
        d = d[s]
    del d[steps[-1]]


