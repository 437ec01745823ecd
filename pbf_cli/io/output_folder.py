"""The output folder's rules: what in it is ours, when it may be written to, and the temporary
files of a writer killed mid-write. Checked before Taichi starts, so bad input never leaves
half-written output."""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

from .checkpoint import CHECKPOINT_DIR
from .manifest import JOURNAL, MANIFEST


class OutputError(ValueError):
    """The output folder cannot be used as asked (bad input: exit code 2)."""


class OutputUnwritable(OutputError):
    """The output folder cannot be written (a runtime failure, exit code 1, not bad input)."""


def prepare_output(out: Path, overwrite: bool, resume: bool = False) -> None:
    """Refuse a file, or a folder holding frames, unless --overwrite (or --resume, which
    continues them); never creates anything."""
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out}: is a file, expected a folder")
    if out.is_dir():
        held = sorted(p.name for p in out.iterdir() if is_ours(p.name))
        if held and not (overwrite or resume):
            raise OutputError(f"--out {out}: already holds {held[0]} (and {len(held) - 1} more "
                              f"outputs); pass --overwrite to replace them or --resume to "
                              f"continue them")
        if not os.access(out, os.W_OK):
            raise OutputUnwritable(f"--out {out}: folder is not writable")


def is_ours(name: str) -> bool:
    return (name.endswith(".ply") and name.startswith(("frame_", "surface_"))) \
        or name in (MANIFEST, JOURNAL, "checkpoint", "preview", "obstacles")


def clear_output(out: Path) -> None:
    for p in out.iterdir():
        if is_ours(p.name):
            shutil.rmtree(p) if p.is_dir() else p.unlink()


FRAME_FILE = re.compile(r"^frame_\d+\.ply$")


TEMPORARY_FILE = re.compile(r"^\..+\.tmp\d+$")


def scene_mismatch(out: Path, found: str, wanted: str) -> str:
    return (f"--out {out}: holds a run of a different scene (scene hash {found[:12]}, this scene "
            f"{wanted[:12]}: a key that changes the physics or the output differs); --resume "
            f"will not mix them: use another --out, or --overwrite to start again")


def remove_temporaries(out: Path) -> None:
    """Temporary files of writers killed mid-write (we hold the lock: none is live)."""
    for d in (out, out / CHECKPOINT_DIR):
        if d.is_dir():
            for p in d.iterdir():
                if TEMPORARY_FILE.match(p.name) and p.is_file():
                    p.unlink(missing_ok=True)
