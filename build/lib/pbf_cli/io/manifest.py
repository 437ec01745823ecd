"""manifest.json: what a run produced, with checksums, rewritten atomically after every frame."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from .ply import write_atomic

MANIFEST = "manifest.json"


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


class Manifest:
    def __init__(self, directory: Path, header: dict[str, Any],
                 frames: list[dict[str, Any]] | None = None):
        self.path = Path(directory) / MANIFEST
        self.data: dict[str, Any] = {**header, "frames": sorted(frames or [],
                                                                key=lambda e: e["frame"])}

    @classmethod
    def load(cls, path: str | Path) -> dict[str, Any]:
        with open(path, encoding="utf-8") as f:
            return json.load(f)

    def add_frame(self, entry: dict[str, Any]) -> None:
        """Insert a frame's entry in frame order; a re-created frame replaces its old entry."""
        frames = [e for e in self.data["frames"] if e["frame"] != entry["frame"]]
        frames.append(entry)
        frames.sort(key=lambda e: e["frame"])
        self.data["frames"] = frames

    def frame_numbers(self) -> list[int]:
        return [e["frame"] for e in self.data["frames"]]

    def write(self) -> None:
        text = json.dumps(self.data, indent=1, sort_keys=False) + "\n"
        write_atomic(self.path, text.encode("utf-8"))
