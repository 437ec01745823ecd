"""A finished (or running) output folder as the look commands see it: manifest, frames, scene.

No Taichi and no optional extra here: plain NumPy and the PLY reader.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..geometry.motion import wall_position
from ..io.ply import read_ply
from ..io.verify import VerifyError, load_manifest
from ..scene.schema import Oscillate, Pusher


class LookError(ValueError):
    """Bad input to a look command (exit code 2): one line naming the folder or option."""


@dataclass
class Frame:
    index: int
    time: float  # simulated seconds
    positions: np.ndarray  # (N, 3) float32, z = 0 in 2D
    attributes: dict[str, np.ndarray]  # vx vy vz density id ..., as in the file


@dataclass
class Run:
    directory: Path
    manifest: dict[str, Any]

    @classmethod
    def open(cls, directory: str | Path) -> "Run":
        try:
            d, data = load_manifest(directory)
        except VerifyError as e:
            raise LookError(str(e)) from None
        return cls(d, data)

    @property
    def dim(self) -> int:
        return int(self.manifest.get("dimension", 3))

    @property
    def scene(self) -> dict[str, Any]:
        return self.manifest.get("scene") or {}

    @property
    def domain(self) -> tuple[np.ndarray, np.ndarray]:
        d = self.scene.get("domain") or {}
        lo = np.zeros(3)
        hi = np.zeros(3)
        lo[: self.dim] = d.get("min", [0.0] * self.dim)
        hi[: self.dim] = d.get("max", [1.0] * self.dim)
        return lo, hi

    @property
    def spacing(self) -> float:
        return float(self.manifest.get("spacing", 0.01))

    @property
    def rest_density(self) -> float:
        return float((self.scene.get("fluid") or {}).get("rest_density", 1000.0))

    @property
    def entries(self) -> list[dict[str, Any]]:
        return sorted(self.manifest["frames"], key=lambda e: e["frame"])

    def pusher(self) -> Pusher | None:
        p = self.scene.get("pusher")
        if not p:
            return None
        o = p.get("oscillate")
        return Pusher(wall=p["wall"], keyframes=tuple(tuple(k) for k in p.get("keyframes", ())),
                      repeat=bool(p.get("repeat", False)),
                      oscillate=Oscillate(**o) if o else None)

    def walls_at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The tank's box at time t, the pusher's wall moved to where it is then."""
        lo, hi = self.domain
        p = self.pusher()
        if p is not None:
            (hi if p.side > 0 else lo)[p.axis] = wall_position(p, t)
        return lo, hi

    def select(self, frames: str | None = None, every: int = 1) -> list[dict[str, Any]]:
        """Manifest entries chosen by --frames (A:B, A:, :B or a comma list) and --every."""
        entries = self.entries
        if not entries:
            raise LookError(f"{self.directory}: the manifest lists no frame yet")
        if frames is not None:
            wanted = parse_frames(frames)
            listed = {e["frame"] for e in entries}
            if isinstance(wanted, list):
                missing = [f for f in wanted if f not in listed]
                if missing:
                    raise LookError(f"--frames: frame {missing[0]} is not in "
                                    f"{self.directory}/manifest.json")
                entries = [e for e in entries if e["frame"] in set(wanted)]
            else:
                a, b = wanted
                entries = [e for e in entries if e["frame"] >= a and (b is None or e["frame"] <= b)]
                if not entries:
                    raise LookError(f"--frames: no frame of {self.directory} lies in {frames}")
        return entries[::every]

    def read(self, entry: dict[str, Any]) -> Frame:
        path = self.directory / entry["file"]
        try:
            data = read_ply(path)
        except (OSError, ValueError, KeyError) as e:
            raise LookError(f"{path}: cannot read the frame ({e})") from None
        for k in ("x", "y", "z"):
            if k not in data:
                raise LookError(f"{path}: no {k} property, not a pbf frame")
        xyz = np.stack([data.pop("x"), data.pop("y"), data.pop("z")], axis=1).astype(np.float32)
        return Frame(int(entry["frame"]), float(entry.get("time", 0.0)), xyz, data)


def parse_frames(spec: str) -> list[int] | tuple[int, int | None]:
    """'A:B', 'A:', ':B' -> (A, B or None); '3,7,9' or '5' -> [3, 7, 9]. LookError if malformed."""
    s = spec.strip()
    m = re.fullmatch(r"(\d*)\s*:\s*(\d*)", s)
    if m:
        a = int(m.group(1)) if m.group(1) else 0
        b = int(m.group(2)) if m.group(2) else None
        if b is not None and a > b:
            raise LookError(f"--frames: expected A <= B in A:B, got {spec!r}")
        return a, b
    if re.fullmatch(r"\d+(\s*,\s*\d+)*", s):
        return [int(x) for x in s.split(",")]
    raise LookError(f"--frames: expected A:B or a comma-separated list of frame numbers, "
                    f"got {spec!r}")
