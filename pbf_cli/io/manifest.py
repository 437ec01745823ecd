"""manifest.json: what a run produced, with checksums.

Written whole (atomically) when a job starts and when it ends; while it runs, each frame's entry
is appended as one JSON line to manifest.journal (and fsynced), so a 10,000-frame run writes a
constant amount per frame instead of the whole manifest again. Readers (`Manifest.load`) merge
the journal into the manifest, a later entry for a frame replacing an earlier one; a last line
torn by a kill is ignored. Writing the manifest whole compacts the journal away.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

from .ply import fsync_dir, write_atomic

MANIFEST = "manifest.json"
JOURNAL = "manifest.journal"


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def read_journal(path: Path) -> list[dict[str, Any]]:
    """The frame entries appended to a journal; a torn (unterminated or garbled) last line and
    lines that are not frame entries are skipped."""
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        return []
    entries = []
    for line in raw.split(b"\n")[:-1]:  # the part after the last newline is torn or empty
        try:
            e = json.loads(line)
        except (ValueError, UnicodeDecodeError, RecursionError):
            continue
        if isinstance(e, dict) and "frame" in e:
            entries.append(e)
    return entries


def _merge(frames: list, extra: list) -> list:
    by_frame = {}
    for e in [*frames, *extra]:
        key = e.get("frame") if isinstance(e, dict) else None
        by_frame[key if isinstance(key, int) and not isinstance(key, bool) else id(e)] = e
    return sorted(by_frame.values(), key=lambda e: (not isinstance(e.get("frame"), int),
                                                    e.get("frame") if isinstance(e.get("frame"),
                                                                                 int) else 0))


class Manifest:
    def __init__(self, directory: Path, header: dict[str, Any],
                 frames: list[dict[str, Any]] | None = None):
        self.path = Path(directory) / MANIFEST
        self.journal = Path(directory) / JOURNAL
        self.data: dict[str, Any] = {**header, "frames": sorted(frames or [],
                                                                key=lambda e: e["frame"])}
        self._listed = {e["frame"] for e in self.data["frames"]}

    @classmethod
    def load(cls, path: str | Path) -> dict[str, Any]:
        """manifest.json with its journal merged in (ValueError if it is not JSON)."""
        path = Path(path)
        with open(path, encoding="utf-8") as f:
            try:
                data = json.load(f)
            except RecursionError:
                raise ValueError("nested too deeply") from None
        extra = read_journal(path.with_name(JOURNAL))
        if extra and isinstance(data, dict) and isinstance(data.get("frames"), list):
            data["frames"] = _merge(data["frames"], extra)
        return data

    def add_frame(self, entry: dict[str, Any]) -> None:
        """Insert a frame's entry in frame order; a re-created frame replaces its old entry.
        Constant time for the usual case, the next frame after the last one."""
        frames, f = self.data["frames"], entry["frame"]
        if frames and frames[-1]["frame"] == f:
            frames[-1] = entry
        elif not frames or frames[-1]["frame"] < f:
            frames.append(entry)
        else:
            frames = [e for e in frames if e["frame"] != f] + [entry]
            frames.sort(key=lambda e: e["frame"])
            self.data["frames"] = frames
        self._listed.add(f)

    def has_frame(self, frame: int) -> bool:
        return frame in self._listed

    def append_frame(self, entry: dict[str, Any]) -> None:
        """add_frame, made durable by one appended journal line (constant cost per frame). On
        failure the journal is cut back, so it never lists a frame the caller then removes."""
        line = (json.dumps(entry, separators=(",", ":")) + "\n").encode("utf-8")
        new = not self.journal.exists()
        fd = os.open(self.journal, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        try:
            size = os.fstat(fd).st_size
            try:
                os.write(fd, line)
                os.fsync(fd)
            except OSError:
                try:
                    os.ftruncate(fd, size)
                except OSError:
                    pass
                raise
        finally:
            os.close(fd)
        if new:
            fsync_dir(self.journal.parent)
        self.add_frame(entry)

    def frame_numbers(self) -> list[int]:
        return [e["frame"] for e in self.data["frames"]]

    def write(self) -> None:
        """The whole manifest, atomically; the journal it now includes is removed."""
        text = json.dumps(self.data, indent=1, sort_keys=False) + "\n"
        write_atomic(self.path, text.encode("utf-8"))
        if self.journal.exists():
            self.journal.unlink()
            fsync_dir(self.path.parent)
