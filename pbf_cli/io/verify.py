"""`pbf verify` and `pbf checksum`: a run folder checked against its manifest or another run.

No Taichi here. Frames are compared exactly by SHA-256, or within a tolerance by the largest
particle displacement, with the frames read back with trimesh.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from ..scene.schema import MAX_FRAMES
from .manifest import MANIFEST, Manifest, sha256_file
from .ply import read_ply

FRAME_FILE = re.compile(r"^frame_(\d+)\.ply$")


class VerifyError(ValueError):
    """The folder or manifest cannot be checked at all (bad input: exit code 2)."""


@dataclass
class Report:
    problems: list[str] = field(default_factory=list)  # one line per bad frame (or run of frames)
    summary: str = ""
    frames: int = 0  # frames checked
    first_bad: int | None = None
    max_displacement: float | None = None  # metres, tolerance mode only

    @property
    def ok(self) -> bool:
        return not self.problems

    def bad(self, frame: int | None, message: str) -> None:
        self.problems.append(message)
        if frame is not None and (self.first_bad is None or frame < self.first_bad):
            self.first_bad = frame


def manifest_path(target: str | Path) -> Path:
    """A run folder or a manifest file -> the manifest file's path."""
    p = Path(target)
    return p / MANIFEST if p.is_dir() else p


def load_manifest(target: str | Path) -> tuple[Path, dict[str, Any]]:
    """(folder holding the frames, manifest data); VerifyError if missing or malformed."""
    path = manifest_path(target)
    if not path.exists():
        what = ("no manifest.json in the folder" if Path(target).is_dir()
                else "no such run folder or manifest file")
        raise VerifyError(f"{target}: {what}")
    try:
        data = Manifest.load(path)
    except (OSError, UnicodeDecodeError) as e:
        raise VerifyError(f"{path}: cannot read the manifest ({getattr(e, 'strerror', None) or e})") \
            from None
    except ValueError as e:
        raise VerifyError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(data, dict) or not isinstance(data.get("frames"), list):
        raise VerifyError(f"{path}: not a pbf manifest (no frames list)")
    for key in ("first_frame", "last_frame"):
        if key in data and not _frame_number(data[key]):
            raise VerifyError(f"{path}: {key} is {_brief(data[key])}, expected a frame number "
                              f"0..{MAX_FRAMES}")
    if data.get("first_frame", 0) > data.get("last_frame", MAX_FRAMES):
        raise VerifyError(f"{path}: first_frame {data['first_frame']} is after last_frame "
                          f"{data['last_frame']}")
    for k, e in enumerate(data["frames"]):
        if not (isinstance(e, dict) and isinstance(e.get("frame"), int)
                and isinstance(e.get("file"), str) and isinstance(e.get("sha256"), str)):
            raise VerifyError(f"{path}: frames[{k}] lacks a frame number, file or sha256")
        if not _frame_number(e["frame"]):
            raise VerifyError(f"{path}: frames[{k}] has frame {_brief(e['frame'])}, expected "
                              f"0..{MAX_FRAMES}")
        if Path(e["file"]).name != e["file"]:
            raise VerifyError(f"{path}: frames[{k}] names {e['file']!r}, expected a bare file name")
    return path.parent, data


def _frame_number(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= MAX_FRAMES


def _brief(v: Any) -> str:
    text = json.dumps(v) if not isinstance(v, int) or abs(v) < 10**18 else f"a {len(str(v))}-digit number"
    return text if len(text) <= 40 else text[:37] + "..."


def _gaps(first: int, last: int, present: Iterable[int]) -> list[tuple[int, int]]:
    """Runs of frame numbers in first..last that are not present, without listing every one."""
    out, expect = [], first
    for n in sorted(p for p in set(present) if first <= p <= last):
        if n > expect:
            out.append((expect, n - 1))
        expect = n + 1
    if expect <= last:
        out.append((expect, last))
    return out


def _runs(numbers: Iterable[int]) -> list[tuple[int, int]]:
    """Sorted integers -> [(first, last), ...] of consecutive runs."""
    out: list[tuple[int, int]] = []
    for n in sorted(numbers):
        if out and n == out[-1][1] + 1:
            out[-1] = (out[-1][0], n)
        else:
            out.append((n, n))
    return out


def _frames_label(a: int, b: int) -> str:
    return f"frame {a}" if a == b else f"frames {a}..{b}"


def _short(h: str) -> str:
    return h[:12]


def verify_dir(target: str | Path) -> Report:
    """Every listed frame exists and matches its SHA-256; none missing, none extra."""
    directory, data = load_manifest(target)
    report = Report()
    entries = data["frames"]
    listed: dict[int, dict] = {}
    for e in entries:
        if e["frame"] in listed:
            report.bad(e["frame"], f"frame {e['frame']}: listed twice in the manifest")
        listed[e["frame"]] = e
    for n in sorted(listed):
        e = listed[n]
        path = directory / e["file"]
        if not path.is_file():
            report.bad(n, f"frame {n}: {e['file']} is missing")
            continue
        try:
            digest = sha256_file(path)
        except OSError as err:
            report.bad(n, f"frame {n}: {e['file']} cannot be read ({err.strerror or err})")
            continue
        if digest != e["sha256"]:
            report.bad(n, f"frame {n}: {e['file']} does not match its checksum (manifest "
                          f"{_short(e['sha256'])}, file {_short(digest)})")
    report.frames = len(listed)

    # Gaps: the folder is meant to hold first_frame..last_frame (an interrupted run is incomplete).
    if listed or "last_frame" in data:
        first = data.get("first_frame", min(listed, default=0))
        last = data.get("last_frame", max(listed, default=first))
        for a, b in _gaps(first, last, listed):
            report.bad(a, f"{_frames_label(a, b)}: missing from the manifest (run incomplete? "
                          f"continue it with pbf run --resume)")

    named = {e["file"] for e in entries}
    extra = []
    for p in directory.iterdir():
        m = FRAME_FILE.match(p.name)
        if m and p.name not in named:
            extra.append((int(m.group(1)), p.name))
    for n, name in sorted(extra):
        report.bad(n, f"frame {n}: {name} is not listed in the manifest (extra frame)")

    if report.ok:
        report.summary = f"{directory}: all {report.frames} frames match {MANIFEST}"
    else:
        report.summary = (f"{directory}: {len(report.problems)} problem(s) in {report.frames} "
                          f"listed frames; first bad frame {report.first_bad}")
    return report


def start_comparison(target: str | Path, against: str | Path):
    """(report, (folder, manifest, frames by number) of the run, the same of the other): the
    run checked against its own manifest first, its problems the report's start."""
    own = verify_dir(target)
    directory, mine = load_manifest(target)
    other_dir, theirs = load_manifest(against)
    report = Report(problems=list(own.problems), first_bad=own.first_bad)
    return (report, (directory, mine, {e["frame"]: e for e in mine["frames"]}),
            (other_dir, theirs, {e["frame"]: e for e in theirs["frames"]}))


def compare_runs(target: str | Path, against: str | Path, tolerance: float | None = None) -> Report:
    """Frame-by-frame comparison of a run (checked against its own manifest first) and another.

    Exact: by SHA-256. With a tolerance [m]: by the largest particle displacement, frames read back
    with trimesh and matched by the `id` attribute where both have it (else by row).
    """
    report, (directory, mine, a), (other_dir, theirs, b) = start_comparison(target, against)
    pa, pb = mine.get("particles"), theirs.get("particles")
    if pa is not None and pb is not None and pa != pb:
        report.bad(min(a.keys() | b.keys(), default=0),
                   f"the runs have different particle counts ({pa} vs {pb})")
    only_a = sorted(a.keys() - b.keys())
    only_b = sorted(b.keys() - a.keys())
    for x, y in _runs(only_a):
        report.bad(x, f"{_frames_label(x, y)}: only in {directory}, not in {against}")
    for x, y in _runs(only_b):
        report.bad(x, f"{_frames_label(x, y)}: only in {against}, not in {directory}")
    worst = 0.0
    for n in sorted(a.keys() & b.keys()):
        ea, eb = a[n], b[n]
        if ea["sha256"] == eb["sha256"]:
            continue
        if tolerance is None:
            report.bad(n, f"frame {n}: differs ({_short(ea['sha256'])} vs {_short(eb['sha256'])})")
            continue
        try:
            d, which = max_displacement(directory / ea["file"], other_dir / eb["file"])
        except (OSError, ValueError, KeyError) as err:
            report.bad(n, f"frame {n}: cannot compare within a tolerance ({err})")
            continue
        worst = max(worst, d)
        if not d <= tolerance:
            report.bad(n, f"frame {n}: particles moved up to {d:.3g} m (particle {which}), "
                          f"more than the tolerance {tolerance:g} m")
    report.frames = len(a.keys() & b.keys())
    note = determinism_difference(mine, theirs, against)
    if tolerance is not None:
        report.max_displacement = worst
    if report.ok:
        how = "identical" if tolerance is None else f"within {tolerance:g} m (max {worst:.3g} m)"
        report.summary = f"{directory}: all {report.frames} frames {how} to {against}"
    else:
        first = f"first frame that differs: {report.first_bad}"
        if tolerance is not None:
            first += f"; max displacement {worst:.3g} m"
        report.summary = (f"{directory}: {len(report.problems)} problem(s) comparing "
                          f"{report.frames} frames with {against}; {first}")
    if note:
        report.summary += "\n" + note
    return report


def _xyz_ids(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    data = read_ply(path)
    for k in ("x", "y", "z"):
        if k not in data:
            raise ValueError(f"{path.name} has no {k} property")
    xyz = np.stack([data["x"], data["y"], data["z"]], axis=1).astype(np.float64)
    ids = data["id"].astype(np.int64) if "id" in data else None
    return xyz, ids


def max_displacement(path_a: Path, path_b: Path) -> tuple[float, int]:
    """(largest distance between the same particle in two frames [m], that particle's id)."""
    xa, ia = _xyz_ids(path_a)
    xb, ib = _xyz_ids(path_b)
    if len(xa) != len(xb):
        raise ValueError(f"{len(xa)} vs {len(xb)} particles")
    if ia is not None and ib is not None:
        xa, xb = xa[np.argsort(ia, kind="stable")], xb[np.argsort(ib, kind="stable")]
        ids = np.sort(ia)
    else:
        ids = np.arange(len(xa))
    if len(xa) == 0:
        return 0.0, -1
    d = np.sqrt(((xa - xb) ** 2).sum(axis=1))
    if not np.isfinite(d).all():
        k = int(np.flatnonzero(~np.isfinite(d))[0])
        return float("inf"), int(ids[k])
    k = int(np.argmax(d))
    return float(d[k]), int(ids[k])


def checksum_lines(target: str | Path, relative: bool = False) -> list[str]:
    """`sha256  path` per frame, from the manifest, in the format `sha256sum -c` reads."""
    directory, data = load_manifest(target)
    lines = []
    for e in sorted(data["frames"], key=lambda e: e["frame"]):
        name = e["file"] if relative else str(Path(target if Path(target).is_dir() else directory)
                                              / e["file"])
        lines.append(f"{e['sha256']}  {name}")
    return lines


# ---------------------------------------------------------------- what the bytes depend on
def determinism_of(data: dict[str, Any]) -> dict[str, Any]:
    """A manifest's determinism record (backend.determinism_record); for one written before it
    was recorded, what its other fields say (such runs compiled with fast maths: native)."""
    rec = data.get("determinism")
    if isinstance(rec, dict):
        return rec
    backend = str(data.get("backend", "")).split()
    return {"mode": "native (before the determinism record)", "pbf": data.get("pbf_version"),
            "taichi": backend[1] if len(backend) > 1 else None,
            "arch": backend[2] if len(backend) > 2 else None}


def describe_determinism(rec: dict[str, Any]) -> str:
    return (f"taichi {rec.get('taichi')} on {rec.get('arch')}, pbf {rec.get('pbf')}, "
            f"{rec.get('mode')} mode")


def determinism_difference(mine: dict[str, Any], theirs: dict[str, Any], other: Any) -> str | None:
    """A sentence naming what the two runs' bytes depend on where they disagree, else None."""
    a, b = determinism_of(mine), determinism_of(theirs)
    keys = ("mode", "pbf", "taichi", "arch")
    if all(a.get(k) == b.get(k) for k in keys):
        return None
    return (f"{other} was made with {describe_determinism(b)}; this run: "
            f"{describe_determinism(a)}. Frames are byte-identical only between runs that agree "
            f"on these (docs/portability.md); compare their physics with --metrics")
