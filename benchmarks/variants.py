"""What the paired timing scripts share: a checkout's modules, whatever its layout."""

from __future__ import annotations

import importlib


def layout_module(package: str, *names: str):
    """The first of `names` that `package` (a checkout's pbf_cli) has: the package was regrouped
    (sim/runner.py, scene/parse.py, sim/backend.py), and older checkouts are still timed."""
    for name in names:
        try:
            return importlib.import_module(f"{package}.{name}")
        except ModuleNotFoundError as e:
            if not f"{package}.{name}".startswith(str(e.name)):
                raise  # the module is there but something it imports is not
            continue
    raise ModuleNotFoundError(f"{package} has none of {names}")

