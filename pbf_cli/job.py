"""A batch job: an output folder, its frames and manifest, around one Simulation.

Checks everything about the output folder before Taichi starts, so bad input never leaves
half-written output.
"""

from __future__ import annotations

import contextlib
import os
import platform
import re
import shutil
import signal
import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from . import __version__
from .io.checkpoint import CHECKPOINT_DIR, Checkpoint, find_checkpoint, save_checkpoint
from .io.lock import LockHeld, OutputLock
from .io.manifest import JOURNAL, MANIFEST, Manifest
from .io.ply import PlyExporter, frame_name
from .layout import MAX_PARTICLES, Layout, plan_layout
from .scene import MAX_FRAMES, Scene, SceneError
from .solver.model import estimate_memory


class OutputError(ValueError):
    """The output folder cannot be used as asked (bad input: exit code 2)."""


class OutputUnwritable(OutputError):
    """The output folder cannot be written (a runtime failure, exit code 1, not bad input)."""


class WriteFailed(OSError):
    """Writing a frame, the manifest or a checkpoint failed (disk full...): exit code 1."""


class JobInterrupted(RuntimeError):
    """SIGTERM / SIGINT: the job stopped after a whole frame (exit code 128 + signal)."""

    def __init__(self, signum: int, frame: int, checkpoint: Path | None, abandoned: bool = False):
        self.signum, self.frame, self.checkpoint = signum, frame, checkpoint
        self.exit_code = 128 + signum
        name = signal.Signals(signum).name
        if abandoned:
            msg = f"interrupted twice ({name}): abandoned the frame in progress"
        else:
            where = (f"checkpoint {checkpoint}" if checkpoint
                     else "no checkpoint (output.checkpoint_every = 0)")
            msg = f"interrupted by {name} after frame {frame}; {where}"
        super().__init__(f"{msg}; continue with the same command and --resume")


def machine_memory(cgroup_root: Path = Path("/sys/fs/cgroup"),
                   proc_cgroup: Path = Path("/proc/self/cgroup")) -> int:
    """The memory this process may use: the machine's, or less where a cgroup limits it (Slurm's
    --mem, Docker's --memory), read from cgroup v2 memory.max or v1 memory.limit_in_bytes of
    this process's cgroup and every cgroup above it."""
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        total = 8 * 2**30
    limit = cgroup_memory_limit(cgroup_root, proc_cgroup)
    return min(total, limit) if limit else total


def cgroup_memory_limit(cgroup_root: Path, proc_cgroup: Path) -> int | None:
    """The tightest memory limit on this process's cgroups [bytes], None if there is none."""
    try:
        lines = Path(proc_cgroup).read_text().splitlines()
    except OSError:
        lines = []
    places = []  # (folder, limit file name)
    for line in lines:
        parts = line.split(":", 2)
        if len(parts) != 3:
            continue
        rel = parts[2].strip().lstrip("/")
        if parts[0] == "0" and parts[1] == "":
            places.append((Path(cgroup_root) / rel, "memory.max"))
        elif "memory" in parts[1].split(","):
            places.append((Path(cgroup_root) / "memory" / rel, "memory.limit_in_bytes"))
    if not places:  # no /proc: the root of a namespaced cgroup view, as in a container
        places = [(Path(cgroup_root), "memory.max"),
                  (Path(cgroup_root) / "memory", "memory.limit_in_bytes")]
    limits = []
    for folder, name in places:
        for d in (folder, *folder.parents):
            if d == Path(cgroup_root).parent:
                break
            try:
                text = (d / name).read_text().strip()
            except OSError:
                continue
            if text.isdigit() and int(text) < 2**60:  # "max", or v1's "unlimited" 2^63 - page
                limits.append(int(text))
    return min(limits) if limits else None


def check_capacity(scene: Scene, layout: Layout | None = None) -> tuple[Layout, int]:
    """Plans the layout and refuses a scene that would not fit this machine's memory."""
    key = "fluid.spacing" if scene.fluid.spacing is not None else "fluid.particles"
    if scene.fluid.spacing is not None:
        # Count before building the lattice: a tiny spacing must not exhaust memory to find out.
        approx = sum(_lattice_estimate(b.size, scene.fluid.spacing) for b in scene.fluid.blocks)
        if approx > MAX_PARTICLES:
            raise SceneError(scene.source, key, f"about {approx:.3g} particles would need more "
                             f"memory than this machine has; use a larger spacing")
    layout = layout or plan_layout(scene)
    if layout.particles < 1:
        raise SceneError(scene.source, key, "the blocks hold no particle at this spacing; "
                                            "use a smaller spacing or larger blocks")
    need = estimate_memory(scene.dim, layout.particles, layout.spacing, scene.solver.kernel_ratio,
                           scene.domain.size, scene.solver.vorticity is not None)
    if scene.obstacles:
        from .geometry import obstacle_memory

        need += obstacle_memory(scene, layout.spacing, scene.solver.kernel_ratio * layout.spacing)
    have = machine_memory()
    if need > 0.8 * have:
        raise SceneError(scene.source, key, f"{layout.particles} particles need about "
                         f"{need / 2**30:.1f} GiB, more than this machine's "
                         f"{have / 2**30:.1f} GiB (or its memory limit) allows")
    return layout, need


def _lattice_estimate(size, spacing) -> float:
    n = 1.0
    for s in size:
        n *= max(s / spacing, 0.0)
    return n


def prepare_output(out: Path, overwrite: bool, resume: bool = False) -> None:
    """Refuse a file, or a folder holding frames, unless --overwrite (or --resume, which
    continues them); never creates anything."""
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out}: is a file, expected a folder")
    if out.is_dir():
        held = sorted(p.name for p in out.iterdir() if _is_ours(p.name))
        if held and not (overwrite or resume):
            raise OutputError(f"--out {out}: already holds {held[0]} (and {len(held) - 1} more "
                              f"outputs); pass --overwrite to replace them or --resume to "
                              f"continue them")
        if not os.access(out, os.W_OK):
            raise OutputUnwritable(f"--out {out}: folder is not writable")


def _is_ours(name: str) -> bool:
    return (name.endswith(".ply") and name.startswith(("frame_", "surface_"))) \
        or name in (MANIFEST, JOURNAL, "checkpoint", "preview", "obstacles")


def clear_output(out: Path) -> None:
    for p in out.iterdir():
        if _is_ours(p.name):
            shutil.rmtree(p) if p.is_dir() else p.unlink()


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
                raise OutputError(_mismatch(self.out, str(previous.get("scene_sha256")), digest))
        else:
            entries = []
            if any(_FRAME.match(p.name) for p in self.out.iterdir()):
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
            raise OutputError(_mismatch(self.out, foreign[0], digest))
        if ckpt is not None and ckpt.state["positions"].shape[0] != self.layout.particles:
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
        from .runner import Simulation, SimulationError

        plan, scene, out = self.plan, self.scene, self.out
        assert plan is not None, "Job.open() first"
        every = scene.output.checkpoint_every
        digest = scene.physics_hash()
        t0 = time.perf_counter()
        with _StopSignals() as stop:
            sim = Simulation(scene, self.layout)
            if plan.start is not None:
                sim.restore(plan.start.state)
            if plan.clear:
                clear_output(out)
            _remove_temporaries(out)
            obstacles = self._write_obstacles()
            self.on_event({"event": "start", "first_frame": plan.first, "last_frame": plan.last,
                           "start_frame": sim.frame, "write_from": plan.write_from,
                           "particles": sim.n, "mode": sim.scene.solver.mode(),
                           "resumed_from": plan.start.frame if plan.start else None})
            manifest = self._manifest(sim, digest)
            if obstacles:
                manifest.data["obstacles"] = obstacles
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
                    if obstacles:
                        from .io.obstacles import frame_translations

                        moved = frame_translations(scene, index * sim.frame_dt)
                        if moved:
                            entry["obstacle_translation"] = moved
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
                           totals["checkpoints"])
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

    def _finish(self, manifest: Manifest, stop: "_StopSignals", error: BaseException | None,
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

    def _write_manifest(self, manifest: Manifest) -> None:
        try:
            manifest.write()
        except OSError as e:
            raise WriteFailed(e.errno, f"cannot write {MANIFEST}: {e.strerror or e}") from None


_FRAME = re.compile(r"^frame_\d+\.ply$")
_TEMPORARY = re.compile(r"^\..+\.tmp\d+$")


def _mismatch(out: Path, found: str, wanted: str) -> str:
    return (f"--out {out}: holds a run of a different scene (scene hash {found[:12]}, this scene "
            f"{wanted[:12]}: a key that changes the physics or the output differs); --resume "
            f"will not mix them: use another --out, or --overwrite to start again")


def _remove_temporaries(out: Path) -> None:
    """Temporary files of writers killed mid-write (we hold the lock: none is live)."""
    for d in (out, out / CHECKPOINT_DIR):
        if d.is_dir():
            for p in d.iterdir():
                if _TEMPORARY.match(p.name) and p.is_file():
                    p.unlink(missing_ok=True)


def _backend_name() -> str:
    try:
        import taichi as ti

        arch = str(ti.lang.impl.current_cfg().arch).split(".")[-1]
        return f"taichi {'.'.join(map(str, ti.__version__))} {arch}"
    except Exception:  # noqa: BLE001 - a record, never a reason to fail
        return "taichi"


def _determinism() -> dict | None:
    try:
        from .backend import determinism_record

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


class _StopSignals:
    """SIGTERM / SIGINT set a flag the frame loop reads between frames; a second one abandons
    the frame in progress at once, unless it arrives inside a critical section (a frame being
    renamed and journalled, a checkpoint, the closing manifest): then it only stops the job at
    the next frame boundary, which the first signal does anyway."""

    SIGNALS = (signal.SIGTERM, signal.SIGINT)

    def __init__(self):
        self.signum: int | None = None
        self._old: dict = {}
        self._critical = 0

    def __enter__(self) -> "_StopSignals":
        if threading.current_thread() is threading.main_thread():
            for s in self.SIGNALS:
                self._old[s] = signal.signal(s, self._handle)
        return self

    def _handle(self, signum, _frame) -> None:
        if self.signum is None:
            self.signum = signum
            return
        if self._critical == 0:
            raise JobInterrupted(signum, -1, None, abandoned=True)

    @contextlib.contextmanager
    def critical(self):
        self._critical += 1
        try:
            yield
        finally:
            self._critical -= 1

    def requested(self) -> bool:
        return self.signum is not None

    def __exit__(self, *exc) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)
        self._old = {}
