"""Checkpoints: the full solver state in DIR/checkpoint/frame_NNNNNN.npz, written atomically.

A checkpoint holds the particle arrays in the solver's *internal* order (it re-sorts particles by
cell every substep, and that order decides the neighbour order and hence the float summation
order), together with the particle ids, the substep counter the boundary jitter hashes, the frame,
the simulated time, the walls (pusher state), the error-target mode's substep floor, the origin
of the solver's local coordinates (positions are stored local, exactly as the solver holds them)
and the scene's physics hash. Restoring those exactly
makes a resumed run continue bit for bit. NumPy `.npz` only, read with allow_pickle=False.
"""

from __future__ import annotations

import re
import sys
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .ply import write_atomic

CHECKPOINT_DIR = "checkpoint"
FORMAT = 1
KEEP = 2  # checkpoints kept at or before the one just written; older ones are deleted
_NAME = re.compile(r"^frame_(\d{6,})\.npz$")
ARRAYS = ("positions", "velocities", "ids", "density_ratio")
SCALARS = ("format", "frame", "time", "tick", "particles", "dimension")


class CheckpointError(ValueError):
    """A checkpoint file that cannot be used (truncated, foreign, inconsistent)."""


@dataclass
class Checkpoint:
    path: Path
    frame: int
    time: float
    scene_sha256: str
    state: dict[str, Any]  # what Simulation.restore takes: arrays + tick, frame, time, walls


def checkpoint_name(frame: int) -> str:
    return f"frame_{frame:06d}.npz"


def list_checkpoints(out: Path) -> list[tuple[int, Path]]:
    """(frame, path) of every checkpoint file in out/checkpoint, newest first."""
    d = Path(out) / CHECKPOINT_DIR
    if not d.is_dir():
        return []
    found = []
    for p in d.iterdir():
        m = _NAME.match(p.name)
        if m:
            found.append((int(m.group(1)), p))
    return sorted(found, reverse=True)


def save_checkpoint(out: Path, state: dict[str, Any], scene_sha256: str, pbf_version: str) -> Path:
    """Write one checkpoint atomically (temporary name, fsync, rename). Pruning goes by the
    simulation time of the run in progress: of the checkpoints at or before this frame the newest
    KEEP stay; later ones (a longer run's, being re-run over an earlier range) are not touched,
    they are pruned once this run passes them."""
    d = Path(out) / CHECKPOINT_DIR
    d.mkdir(exist_ok=True)
    frame = int(state["frame"])
    n, dim = state["positions"].shape
    arrays = {
        "format": np.int64(FORMAT),
        "pbf_version": np.str_(pbf_version),
        "scene_sha256": np.str_(scene_sha256),
        "frame": np.int64(frame),
        "time": np.float64(state["time"]),
        "tick": np.int64(state["tick"]),
        "neighbour_capacity": np.int64(state.get("neighbour_capacity", 0)),
        "substep_floor": np.int64(state.get("substep_floor", 0)),
        "particles": np.int64(n),
        "dimension": np.int64(dim),
        "walls_min": np.asarray(state["walls_min"], dtype=np.float64),
        "walls_max": np.asarray(state["walls_max"], dtype=np.float64),
        "origin": np.asarray(state.get("origin", (0.0,) * dim), dtype=np.float64),
        "positions": np.ascontiguousarray(state["positions"], dtype=np.float32),
        "velocities": np.ascontiguousarray(state["velocities"], dtype=np.float32),
        "ids": np.ascontiguousarray(state["ids"], dtype=np.int32),
        "density_ratio": np.ascontiguousarray(state["density_ratio"], dtype=np.float32),
    }
    flows = {k: np.asarray(v) for k, v in state.items() if k.startswith("flow_")}
    arrays.update(flows)  # a changing count's books (sim/flow.py FlowBooks)
    if state.get("body_state") is not None:  # rigid bodies (issue 25): x, q, v, w, ... per body
        arrays["body_state"] = np.ascontiguousarray(state["body_state"], dtype=np.float64)
    path = d / checkpoint_name(frame)
    write_atomic(path, lambda f: np.savez(f, **arrays))
    behind = [p for f, p in list_checkpoints(out) if f <= frame]
    for old in behind[KEEP:]:
        old.unlink(missing_ok=True)
    return path


def load_checkpoint(path: Path) -> Checkpoint:
    """Read and check one checkpoint; CheckpointError if it is damaged or inconsistent."""
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as e:
        raise CheckpointError(f"{path}: unreadable checkpoint ({e})") from None
    missing = [k for k in (*SCALARS, *ARRAYS, "scene_sha256", "walls_min", "walls_max")
               if k not in data]
    if missing:
        raise CheckpointError(f"{path}: not a pbf checkpoint (no {missing[0]})")
    if int(data["format"]) != FORMAT:
        raise CheckpointError(f"{path}: checkpoint format {int(data['format'])}, expected {FORMAT}")
    n, dim = int(data["particles"]), int(data["dimension"])
    expect = {"positions": ((n, dim), np.float32), "velocities": ((n, dim), np.float32),
              "ids": ((n,), np.int32), "density_ratio": ((n,), np.float32)}
    for k, (shape, dtype) in expect.items():
        if data[k].shape != shape or data[k].dtype != dtype:
            raise CheckpointError(f"{path}: {k} has shape {data[k].shape} {data[k].dtype}, "
                                  f"expected {shape} {np.dtype(dtype)}")
    flows = {k: data[k] for k in data if k.startswith("flow_")}
    if flows:  # a changing count: ids unique and below the next one to be given
        ids = np.sort(data["ids"])
        next_id = int(flows["flow_counters"][0]) if "flow_counters" in flows else -1
        if len(ids) and (np.any(ids[1:] == ids[:-1]) or ids[0] < 0 or ids[-1] >= next_id):
            raise CheckpointError(f"{path}: particle ids are not unique ids below {next_id}")
    elif not np.array_equal(np.sort(data["ids"]), np.arange(n, dtype=np.int32)):
        raise CheckpointError(f"{path}: particle ids are not a permutation of 0..{n - 1}")
    state = {k: data[k] for k in ARRAYS}
    state.update(flows)
    state.update(frame=int(data["frame"]), time=float(data["time"]), tick=int(data["tick"]),
                 neighbour_capacity=int(data.get("neighbour_capacity", 0)),
                 substep_floor=int(data.get("substep_floor", 0)),
                 walls_min=tuple(float(x) for x in data["walls_min"]),
                 walls_max=tuple(float(x) for x in data["walls_max"]),
                 origin=tuple(float(x) for x in data.get("origin", np.zeros(dim))))
    if "body_state" in data:
        state["body_state"] = data["body_state"]
    return Checkpoint(Path(path), state["frame"], state["time"], str(data["scene_sha256"]), state)


def find_checkpoint(out: Path, scene_sha256: str, at_most: int | None = None,
                    warn=None) -> tuple[Checkpoint | None, list[str]]:
    """The newest usable checkpoint for this scene hash with frame <= at_most.

    Returns (checkpoint or None, hashes of the checkpoints that belong to other scenes).
    Damaged checkpoints are skipped with a warning (a kill during a write leaves only a
    temporary file, so damage means the disk lost data).
    """
    warn = warn or (lambda msg: print(f"warning: {msg}", file=sys.stderr))
    foreign: list[str] = []
    for frame, path in list_checkpoints(out):
        if at_most is not None and frame > at_most:
            continue
        try:
            ckpt = load_checkpoint(path)
        except CheckpointError as e:
            warn(f"{e}; skipped")
            continue
        if ckpt.scene_sha256 != scene_sha256:
            foreign.append(ckpt.scene_sha256)
            continue
        return ckpt, foreign
    return None, foreign
