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



def advance(sim):
    """One frame of a Simulation as its own `pbf run` drives it; returns its FrameStep (or the
    old API's tuple). Older checkouts took the frame's start speed (`advance_frame(max_speed)`,
    their substeps chosen once per frame); newer ones step by CFL substep by substep."""
    import inspect

    if "max_speed" in inspect.signature(sim.advance_frame).parameters:
        return sim.advance_frame(sim.solver.max_speed())
    return sim.advance_frame()


def substeps_of(step) -> int:
    return step[0] if isinstance(step, tuple) else step.substeps
