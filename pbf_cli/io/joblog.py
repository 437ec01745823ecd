"""What a job says on stderr while it runs: JSON lines for farm log parsers, or short text lines.

`--log-format json`: one JSON object per line, each with an "event" key:
  start        first_frame, last_frame, start_frame, write_from, particles, resumed_from
  frame        frame, last_frame, time [s], wall_seconds (this frame), substeps, iterations,
               mean/max_density_ratio, mean/max_compression, max_speed, ..., eta_seconds
  checkpoint   frame, file, seconds
  interrupted  signal, frame, checkpoint
  warning      message
  lock_taken_over  pid, host, job_id (a stale lock: dead process, same Slurm job, old heartbeat)
  done         frames_written, wall_seconds
  error        exit_code, message (then the process exits with that code)
"""

from __future__ import annotations

import json
import math
import sys
from typing import Any, TextIO


def _clean(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None  # JSON has no NaN / inf
    return v


class JsonLog:
    """Progress callback (FrameReport) and event sink writing one JSON object per line."""

    def __init__(self, stream: TextIO | None = None, frames: bool = True):
        self.stream = stream or sys.stderr
        self.frames = frames  # False with --quiet: events only
        self.start_frame: int | None = None
        self.simulated = 0
        self.wall = 0.0

    def emit(self, obj: dict) -> None:
        self.stream.write(json.dumps({k: _clean(v) for k, v in obj.items()},
                                     separators=(",", ":")) + "\n")
        self.stream.flush()

    def event(self, obj: dict) -> None:
        if obj.get("event") == "start":
            self.start_frame = obj.get("start_frame")
        self.emit(obj)

    def __call__(self, r) -> None:
        self.simulated += 1
        self.wall += r.wall_seconds
        remaining = max(r.last_frame - r.frame, 0)
        eta = self.wall / self.simulated * remaining
        if not self.frames:
            return
        self.emit({"event": "frame", "frame": r.frame, "last_frame": r.last_frame,
                   "time": round(r.time, 9), "wall_seconds": round(r.wall_seconds, 6),
                   **{k: v for k, v in r.stats.items()},
                   "iterations": r.iterations, "eta_seconds": round(eta, 3)})

    def close(self) -> None:
        pass


def text_event(obj: dict, stream: TextIO | None = None) -> None:
    """The few events worth a line in text mode (the progress bar or frame lines do the rest)."""
    stream = stream or sys.stderr
    kind = obj.get("event")
    if kind == "start" and obj.get("resumed_from") is not None:
        line = (f"resuming from the checkpoint at frame {obj['resumed_from']}, writing frames "
                f"{obj['write_from']}..{obj['last_frame']}")
    elif kind == "start" and obj.get("write_from", 0) > obj.get("start_frame", 0):
        line = (f"simulating from frame {obj['start_frame']}, writing frames "
                f"{obj['write_from']}..{obj['last_frame']}")
    elif kind == "warning":
        line = f"warning: {obj['message']}"
    elif kind == "lock_taken_over":
        line = (f"warning: took over the stale lock of pid {obj.get('pid')} on host "
                f"{obj.get('host')} (no longer running, or its heartbeat stopped)")
    else:
        return
    stream.write(line + "\n")
    stream.flush()
