"""A batch job: an output folder, its frames and manifest, around one Simulation.

Checks everything about the output folder before Taichi starts, so bad input never leaves
half-written output. Past ~400 lines because it is one thing, the Job's life (open, plan a
resume, run, close the record); what it uses has rooms of its own: the memory check
(sim/capacity.py), the folder's rules (io/output_folder.py), the stop signals (sim/signals.py).
"""

from __future__ import annotations

import platform
import re
import signal
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from . import __version__
from .geometry.seeding import Layout
from .io.checkpoint import Checkpoint, find_checkpoint, save_checkpoint
from .io.lock import LockHeld, OutputLock
from .io.manifest import MANIFEST, Manifest
from .io.output_folder import (
    FRAME_FILE,
    OutputError,
    OutputUnwritable,
    clear_output,
    prepare_output,
    remove_temporaries,
    scene_mismatch,
)
from .io.ply import PlyExporter, frame_name
from .scene.schema import MAX_FRAMES, Scene
from .sim.signals import JobInterrupted, StopSignals


class WriteFailed(OSError):
    """Writing a frame, the manifest or a checkpoint failed (disk full...): exit code 1."""


@dataclass
class JobResult:
    frames_written: int
    particles: int
    wall_seconds: float
    substeps: int
    first_frame: int = 0  # the range this job was asked for
    last_frame: int = 0
    resumed_from: int | None = None  # checkpoint frame, None = simulated from the start
    checkpoints: int = 0
    flow: dict | None = None  # initial, emitted, removed, present (sim/flow.py balance)


def frame_range(spec: str, scene_frames: int) -> tuple[int, int]:
    """A --frames value -> (first, last) frame, both written: "N" is 0..N (frame 0 is the initial
    state), "A:B" is A..B, "A:" is A..scene.frames. ValueError with a one-line reason."""
    m = re.fullmatch(r"\s*(\d*)\s*(:?)\s*(\d*)\s*", spec)
    if not m or not (m.group(1) or m.group(3)) or (not m.group(2) and not m.group(1)):
        raise ValueError(f"expected N or A:B (frame numbers), got {spec!r}")
    digits = max(len(m.group(1).lstrip("0")), len(m.group(3).lstrip("0")))
    if digits > len(str(MAX_FRAMES)):  # before int(): a 5000-digit number is no frame either
        raise ValueError(f"expected frame numbers <= {MAX_FRAMES} (the scene's frame limit), "
                         f"got a {digits}-digit number")
    if not m.group(2):
        first, last = 0, int(m.group(1))
    else:
        first = int(m.group(1)) if m.group(1) else 0
        last = int(m.group(3)) if m.group(3) else scene_frames
    if first > last:
        raise ValueError(f"expected A <= B in A:B, got {first}:{last}")
    if last > MAX_FRAMES:
        raise ValueError(f"expected frame numbers <= {MAX_FRAMES} (the scene's frame limit), "
                         f"got {last}")
    return first, last


@dataclass
class ResumePlan:
    first: int  # frames this job is asked to have written: first..last
    last: int
    start: Checkpoint | None  # state to continue from; None = the seeded initial state
    write_from: int  # frames before it are simulated but not (re)written
    kept: list[dict]  # entries of the existing manifest still valid (their files exist)
    previous: dict | None  # the manifest found in the folder
    finished: bool = False  # every frame asked for is already there: nothing to do
    clear: bool = False  # remove earlier outputs first (a fresh run)


class Job:
    """One run into one folder: lock it, plan (fresh, overwrite or resume), simulate, write.

    Use as a context manager; `open()` raises OutputError (bad input) before Taichi is needed,
    `run()` needs Taichi initialised. Frames, the manifest and checkpoints are each written
    atomically, so a job killed at any moment leaves a folder that `--resume` continues.
    """

    def __init__(self, scene: Scene, out: Path, layout: Layout, first: int = 0,
                 last: int | None = None, overwrite: bool = False, resume: bool = False,
                 on_event: Callable[[dict], None] | None = None,
                 after_write: Callable[[dict, dict], dict] | None = None):
        """after_write(entry, manifest header) runs after each frame file is written and
        returns more keys for its manifest entry (previews, surfaces written beside it)."""
        if overwrite and resume:
            raise OutputError("--overwrite and --resume exclude each other: --overwrite starts "
                              "again, --resume continues")
        self.scene, self.out, self.layout = scene, Path(out), layout
        self.first = first
        self.last = scene.scene.frames if last is None else last
        if not 0 <= self.first <= self.last:
            raise OutputError(f"--frames: expected 0 <= A <= B, got {self.first}:{self.last}")
        self.overwrite, self.resume = overwrite, resume
        self.on_event = on_event or (lambda e: None)
        self.after_write = after_write
        self.lock = OutputLock(self.out)
        self.plan: ResumePlan | None = None
        self._created = False

    # ------------------------------------------------------------------ folder, lock, plan
    def open(self) -> "Job":
        prepare_output(self.out, self.overwrite, self.resume)
        if not self.out.exists():
            try:
                self.out.mkdir(parents=True)
            except OSError as e:
                raise OutputUnwritable(f"--out {self.out}: cannot create the folder "
                                       f"({e.strerror or e})") from None
            self._created = True
        try:
            self.lock.acquire()
        except LockHeld as e:
            self._remove_if_created()
            raise OutputError(str(e)) from None
        except OSError as e:
            self._remove_if_created()
            raise OutputUnwritable(f"--out {self.out}: cannot create the lock file "
                                   f"({e.strerror or e})") from None
        try:
            if self.lock.took_over:
                o = self.lock.took_over
                self.on_event({"event": "lock_taken_over", "pid": o.get("pid"),
                               "host": o.get("host"), "job_id": o.get("job_id")})
            self.plan = self._plan()
        except BaseException:
            self.close()
            raise
        return self

    def close(self) -> None:
        self.lock.release()
        self._remove_if_created()

    def _remove_if_created(self) -> None:
        if self._created:
            try:
                self.out.rmdir()  # only while still empty: nothing was written
            except OSError:
                pass

    def __enter__(self) -> "Job":
        return self.open() if self.plan is None else self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def finished(self) -> bool:
        return self.plan is not None and self.plan.finished

    def _plan(self) -> ResumePlan:
        first, last = self.first, self.last
        if not self.resume:
            return ResumePlan(first, last, None, first, [], None, clear=True)
        digest = self.scene.physics_hash()
        previous = None
        path = self.out / MANIFEST
        if path.exists():
            try:
                previous = Manifest.load(path)
                entries = [e for e in previous["frames"] if isinstance(e["frame"], int)
                           and isinstance(e["file"], str)]
            except (OSError, ValueError, KeyError, TypeError) as e:
                raise OutputError(f"--out {self.out}: {MANIFEST} is unreadable ({e}); cannot "
                                  f"resume, pass --overwrite to start again") from None
            if previous.get("scene_sha256") != digest:
                raise OutputError(scene_mismatch(self.out, str(previous.get("scene_sha256")), digest))
        else:
            entries = []
            if any(FRAME_FILE.match(p.name) for p in self.out.iterdir()):
                raise OutputError(f"--out {self.out}: holds frames but no {MANIFEST}; cannot "
                                  f"resume, pass --overwrite to start again")
        kept = [e for e in entries if (self.out / e["file"]).is_file()]
        present = {e["frame"] for e in kept}
        gap = next((f for f in range(first, last + 1) if f not in present), None)
        if gap is None:
            return ResumePlan(first, last, None, last + 1, kept, previous, finished=True)
        warn = (lambda msg: self.on_event({"event": "warning", "message": msg}))
        ckpt, foreign = find_checkpoint(self.out, digest, at_most=gap, warn=warn)
        if ckpt is None and foreign and previous is None:
            raise OutputError(scene_mismatch(self.out, foreign[0], digest))
        if ckpt is not None and not self.scene.has_flow and \
                ckpt.state["positions"].shape[0] != self.layout.particles:
            raise OutputError(f"--out {self.out}: checkpoint {ckpt.path.name} holds "
                              f"{ckpt.state['positions'].shape[0]} particles, the scene "
                              f"{self.layout.particles}")
        # Frames before the gap are listed and on disk (each frame's entry is journalled after
        # its atomic rename), so they stand; every frame from the gap on is re-created.
        return ResumePlan(first, last, ckpt, gap, kept, previous)

    # ------------------------------------------------------------------ the run
    def run(self, progress: Callable | None = None) -> JobResult:
        """Simulate and write (Taichi initialised). Raises WriteFailed, JobInterrupted,
        SimulationError; whatever is on disk stays consistent."""
        from .sim.runner import Simulation, SimulationError

        plan, scene, out = self.plan, self.scene, self.out
        assert plan is not None, "Job.open() first"
        every = scene.output.checkpoint_every
        digest = scene.physics_hash()
        t0 = time.perf_counter()
        with StopSignals() as stop:
            sim = Simulation(scene, self.layout)
            if plan.start is not None:
                sim.restore(plan.start.state)
            if plan.clear:
                clear_output(out)
            remove_temporaries(out)
            obstacles = self._write_obstacles()
            bodies = self._write_bodies()  # rigid bodies (issue 25): bodies/NAME.ply
            self.on_event({"event": "start", "first_frame": plan.first, "last_frame": plan.last,
                           "start_frame": sim.frame, "write_from": plan.write_from,
                           "particles": sim.n, "mode": sim.scene.solver.mode(),
                           "resumed_from": plan.start.frame if plan.start else None})
            manifest = self._manifest(sim, digest)
            if obstacles:
                manifest.data["obstacles"] = obstacles
            if bodies:
                manifest.data["bodies"] = bodies
            with stop.critical():
                self._write_manifest(manifest)
            exporter = PlyExporter(out, scene.dim, scene.output.attributes,
                                   scene.fluid.rest_density)
            totals = {"frames": 0, "substeps": 0, "checkpoints": 0}
            last_checkpoint: list = [plan.start.frame if plan.start else None,
                                     plan.start.path if plan.start else None]
            frame_start = [time.perf_counter()]

            def write(index: int, state: dict, stats: dict) -> None:
                with stop.critical():  # a second signal waits: no frame renamed but unlisted
                    listed = manifest.has_frame(index)
                    try:
                        name, sha = exporter.write(index, state)
                    except OSError as e:
                        raise WriteFailed(e.errno, f"cannot write {frame_name(index)}: "
                                                   f"{e.strerror or e}") from None
                    now = time.perf_counter()
                    entry = {"frame": index, "file": name,
                             "time": round(index * sim.frame_dt, 12), "sha256": sha,
                             "wall_seconds": round(now - frame_start[0], 6), **stats}
                    if sim.flow is not None:
                        manifest.data["flow"] = sim.flow.balance(len(state["positions"]))
                    if obstacles:
                        from .io.obstacles import frame_poses

                        entry.update(frame_poses(scene, index * sim.frame_dt))
                    if self.after_write is not None:
                        try:
                            entry.update(self.after_write(entry, manifest.data))
                        except OSError as e:
                            raise WriteFailed(e.errno, f"frame {index}: {e.strerror or e}") \
                                from None
                        now = time.perf_counter()  # the next frame's time starts after them
                    try:
                        manifest.append_frame(entry)
                    except OSError as e:
                        if not listed:  # keep the folder exactly as the manifest on disk lists it
                            (out / name).unlink(missing_ok=True)
                        raise WriteFailed(e.errno, f"cannot write {MANIFEST}: "
                                                   f"{e.strerror or e}") from None
                frame_start[0] = now
                totals["frames"] += 1
                totals["substeps"] += stats["substeps"]

            def checkpoint() -> None:
                c0 = time.perf_counter()
                try:
                    with stop.critical():
                        path = save_checkpoint(out, sim.snapshot(), digest, __version__)
                except OSError as e:
                    raise WriteFailed(e.errno, f"cannot write checkpoint for frame {sim.frame}: "
                                               f"{e.strerror or e}") from None
                last_checkpoint[:] = [sim.frame, path]
                totals["checkpoints"] += 1
                self.on_event({"event": "checkpoint", "frame": sim.frame,
                               "file": str(path.relative_to(out)),
                               "seconds": round(time.perf_counter() - c0, 6)})

            def after_frame(report) -> None:
                if every and report.frame % every == 0:
                    checkpoint()
                if progress is not None:
                    progress(report)

            try:
                sim.run(plan.last, write, after_frame, plan.write_from, stop.requested)
                with stop.critical():
                    interrupted = stop.signum is not None and sim.frame < plan.last
                    if every and last_checkpoint[0] != sim.frame:
                        checkpoint()  # at the end (chunks continue from it) or on a signal
                    self._finish(manifest, stop, None, interrupted)
            except BaseException as e:  # blow-up, write failure, second signal: say so, re-raise
                if manifest.data["jobs"][-1]["status"] == "running":
                    self._finish(manifest, stop, e)
                if isinstance(e, SimulationError):  # frames written so far stay valid and listed
                    self.on_event({"event": "failed", "frame": sim.frame, "message": str(e)})
                raise
            if interrupted:
                self.on_event({"event": "interrupted", "signal": signal.Signals(stop.signum).name,
                               "frame": sim.frame,
                               "checkpoint": str(last_checkpoint[1]) if every else None})
                raise JobInterrupted(stop.signum, sim.frame, last_checkpoint[1] if every else None)
        result = JobResult(totals["frames"], sim.n, time.perf_counter() - t0, totals["substeps"],
                           plan.first, plan.last, plan.start.frame if plan.start else None,
                           totals["checkpoints"],
                           sim.flow.balance(sim.solver.live_count) if sim.flow else None)
        self.on_event({"event": "done", "frames_written": result.frames_written,
                       "wall_seconds": round(result.wall_seconds, 6)})
        return result

    def _manifest(self, sim, digest: str) -> Manifest:
        plan, scene = self.plan, self.scene
        previous = plan.previous or {}
        kept = [] if plan.clear else plan.kept
        frames = [e["frame"] for e in kept]
        jobs = list(previous.get("jobs", [])) if not plan.clear else []
        jobs.append({"started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "host": socket.gethostname(),
                     "pbf_version": __version__, "frames": [plan.first, plan.last],
                     "resumed_from": plan.start.frame if plan.start else None,
                     "status": "running"})
        return Manifest(self.out, {
            "pbf_version": __version__,
            "platform": f"{platform.system()} {platform.machine()}",
            "backend": _backend_name(),
            "cpu": _cpu_name(),
            "determinism": _determinism(),
            "scene_file": scene.source,
            "scene_sha256": digest,
            "dimension": scene.dim,
            "particles": sim.n,
            "spacing": self.layout.spacing,
            "kernel_radius": sim.model.h,
            "particle_mass": sim.model.rest_volume * scene.fluid.rest_density,
            "scene": scene.to_dict(),
            "first_frame": min([plan.first, *frames]),
            "last_frame": max([plan.last, *frames]),
            "complete": False,
            "checkpoint_every": scene.output.checkpoint_every,
            "solver_mode": sim.scene.solver.mode(),
            "jobs": jobs,
        }, kept)

    def _finish(self, manifest: Manifest, stop: "StopSignals", error: BaseException | None,
                interrupted: bool = False) -> None:
        """The job's closing record (status, last frame, completeness), manifest compacted. After
        an error it is best effort: the journal already lists every frame on disk."""
        with stop.critical():  # no abandoning half way through the closing record
            self._close_record(manifest, error, interrupted)

    def _close_record(self, manifest: Manifest, error: BaseException | None,
                      interrupted: bool) -> None:
        job = manifest.data["jobs"][-1]
        if error is None:
            job["status"] = "interrupted" if interrupted else "done"
        elif isinstance(error, JobInterrupted):
            job["status"] = "interrupted"
        else:
            job["status"] = "failed"
            job["exit_code"] = 1
            job["error"] = str(error).splitlines()[0] if str(error) else type(error).__name__
        job["last_written"] = max(manifest.frame_numbers(), default=None)
        if self.scene.bodies:  # bodies.csv from every listed frame's poses
            from .io.bodies import write_csv

            try:
                write_csv(self.out, manifest.data["frames"])
            except OSError:
                if error is None:
                    raise
        listed = set(manifest.frame_numbers())
        manifest.data["complete"] = all(f in listed for f in range(
            manifest.data["first_frame"], manifest.data["last_frame"] + 1))
        try:
            self._write_manifest(manifest)
        except WriteFailed:
            if error is None:
                raise

    def _write_obstacles(self) -> list[dict]:
        if not self.scene.obstacles:
            return []
        from .io.obstacles import write_obstacles

        try:
            return write_obstacles(self.out, self.scene)
        except OSError as e:
            raise WriteFailed(e.errno, f"cannot write the obstacles: {e.strerror or e}") from None

    def _write_bodies(self) -> list[dict]:
        if not self.scene.bodies:
            return []
        from .io.bodies import write_bodies

        try:
            return write_bodies(self.out, self.scene)
        except OSError as e:
            raise WriteFailed(e.errno, f"cannot write the bodies: {e.strerror or e}") from None

    def _write_manifest(self, manifest: Manifest) -> None:
        try:
            manifest.write()
        except OSError as e:
            raise WriteFailed(e.errno, f"cannot write {MANIFEST}: {e.strerror or e}") from None


def _backend_name() -> str:
    try:
        import taichi as ti

        arch = str(ti.lang.impl.current_cfg().arch).split(".")[-1]
        return f"taichi {'.'.join(map(str, ti.__version__))} {arch}"
    except Exception:  # noqa: BLE001 - a record, never a reason to fail
        return "taichi"


def _determinism() -> dict | None:
    try:
        from .sim.backend import determinism_record

        return determinism_record()
    except Exception:  # noqa: BLE001 - a record, never a reason to fail
        return None


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()
