"""`pbf status`: what an output folder holds, read from the folder alone (works after the Slurm
jobs are gone): frames done of the total, the newest checkpoint, whether the manifest verifies,
how the last job ended, and for a submitted scene each chunk's outcome from its log."""

from __future__ import annotations

import json
import statistics
from dataclasses import dataclass, field
from pathlib import Path

from ..io.checkpoint import list_checkpoints
from ..io.manifest import MANIFEST
from ..io.verify import VerifyError, load_manifest, verify_dir
from .submit import read_plan


@dataclass
class FolderStatus:
    folder: Path
    frames_done: int = 0
    frames_total: int | None = None
    checkpoint: int | None = None  # newest checkpoint's frame
    verifies: bool = False
    problem: str = ""  # the first problem verify found, or why there is no manifest
    last_job: str = ""  # status of the manifest's last job
    error: str = ""  # the last failure: exit code and one-line error
    chunks: list[dict] = field(default_factory=list)  # submitted chunks and how each ended
    wall_seconds: float = 0.0  # frames' simulation wall time (sum)
    mean_error: float | None = None  # mean of the frames' solver error (mean compression)
    max_density_ratio: float | None = None

    @property
    def state(self) -> str:
        if self.error:
            return "failed"
        if self.frames_total is not None and self.frames_done == self.frames_total \
                and self.verifies:
            return "done"
        return self.last_job or "not started"


def last_error(log: Path) -> dict | None:
    """The last `error` event of a chunk's JSON log, or None."""
    try:
        lines = log.read_text(errors="replace").splitlines()
    except OSError:
        return None
    for line in reversed(lines):
        try:
            e = json.loads(line)
        except ValueError:
            continue
        if isinstance(e, dict) and e.get("event") == "error":
            return e
        if isinstance(e, dict) and e.get("event") in ("done", "start"):
            return None  # a later run of the chunk got past it
    return None


def _ran(log: Path) -> bool:
    return log.is_file() and log.stat().st_size > 0


def folder_status(folder: Path) -> FolderStatus:
    st = FolderStatus(Path(folder))
    plan = read_plan(folder)
    if plan is not None and isinstance(plan.get("frames"), int):
        st.frames_total = plan["frames"] + 1
    try:
        _, data = load_manifest(folder)
    except VerifyError as e:
        data = None
        st.problem = str(e)
    if data is not None:
        report = verify_dir(folder)
        st.verifies = report.ok
        st.problem = report.problems[0] if report.problems else ""
        on_disk = [e for e in data["frames"] if (Path(folder) / e["file"]).is_file()]
        st.frames_done = len({e["frame"] for e in on_disk})
        if st.frames_total is None and isinstance(data.get("last_frame"), int):
            st.frames_total = data["last_frame"] + 1 - int(data.get("first_frame", 0))
        jobs = data.get("jobs") or [{}]
        st.last_job = str(jobs[-1].get("status", ""))
        if st.last_job == "failed":
            st.error = f"exit {jobs[-1].get('exit_code', 1)}: {jobs[-1].get('error', '')}"
        simulated = [e for e in on_disk if e.get("substeps")]
        st.wall_seconds = sum(float(e.get("wall_seconds", 0.0)) for e in simulated)
        errors = [e["solver_error"] for e in simulated
                  if isinstance(e.get("solver_error"), (int, float)) and e["solver_error"] >= 0]
        st.mean_error = statistics.fmean(errors) if errors else None
        dens = [e["max_density_ratio"] for e in on_disk
                if isinstance(e.get("max_density_ratio"), (int, float))]
        st.max_density_ratio = max(dens) if dens else None
    ckpts = list_checkpoints(folder)
    st.checkpoint = ckpts[0][0] if ckpts else None
    if plan is not None:
        listed = {e["frame"] for e in (data or {}).get("frames", [])}
        for c in plan["chunks"]:
            log = Path(folder) / str(c.get("log", ""))
            err = last_error(log)
            a, b = c.get("first"), c.get("last")
            if err is not None:
                how = f"exit {err.get('exit_code')}: {err.get('message', '')}"
                if not st.error:
                    st.error = f"chunk {c.get('index')} {how}"
            elif isinstance(a, int) and isinstance(b, int) and all(
                    f in listed for f in range(a, b + 1)):
                how = "done"
            elif _ran(log):
                how = "started, incomplete"
            else:
                how = "not run"
            st.chunks.append({**c, "outcome": how})
    return st


EXIT_FAILED, EXIT_INCOMPLETE = 1, 3


def exit_code(statuses: list[FolderStatus]) -> int:
    """`pbf status`'s exit code: 0 all done, EXIT_FAILED if any folder failed (a chunk or job
    error, or frames that do not verify), else EXIT_INCOMPLETE if any has frames missing."""
    if any(s.error or (s.frames_done and not s.verifies) for s in statuses):
        return EXIT_FAILED
    if any(s.state != "done" for s in statuses):
        return EXIT_INCOMPLETE
    return 0


def status_lines(st: FolderStatus) -> list[str]:
    total = "?" if st.frames_total is None else st.frames_total
    ck = "none" if st.checkpoint is None else f"frame {st.checkpoint}"
    ver = "verifies" if st.verifies else f"does not verify ({st.problem})" if st.problem \
        else "does not verify"
    lines = [f"{st.folder}: {st.state}, frames {st.frames_done}/{total}, last checkpoint {ck}, "
             f"{MANIFEST} {ver}"]
    for c in st.chunks:
        job = f" (Slurm job {c['job_id']})" if c.get("job_id") else ""
        lines.append(f"  chunk {c['index']}: frames {c['first']}..{c['last']}{job}: "
                     f"{c['outcome']}")
    if st.error and not st.chunks:
        lines.append(f"  last job failed: {st.error}")
    return lines


def table_lines(statuses: list[FolderStatus]) -> list[str]:
    """Speed against error, one row per folder: simulation wall time and the solver's error."""
    rows = [("folder", "frames", "wall_s", "ms/frame", "mean_error", "max_rho/rho0")]
    for st in statuses:
        simulated = max(st.frames_done - 1, 1)
        rows.append((st.folder.name, f"{st.frames_done}/{st.frames_total or '?'}",
                     f"{st.wall_seconds:.2f}", f"{st.wall_seconds / simulated * 1e3:.1f}",
                     "-" if st.mean_error is None else f"{st.mean_error:.2e}",
                     "-" if st.max_density_ratio is None else f"{st.max_density_ratio:.4f}"))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return ["  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in
                      enumerate(zip(r, widths))).rstrip() for r in rows]
