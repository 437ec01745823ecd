"""DIR/pbf.lock: one job per output folder.

The lock file names its owner (pid, host and, under Slurm, the scheduler's job id) for people and
for other hosts; the owner also holds an flock() on it for as long as it lives, so two jobs racing
for a stale lock cannot both win, and refreshes the file's modification time every
HEARTBEAT_SECONDS (a heartbeat, stamped by the file server on shared storage).

A lock is stale, and taken over, when
  - its owner ran on this host and that process is gone, or
  - it names the same scheduler job id as ours (SLURM_JOB_ID): the scheduler runs one instance of
    a job at a time, so the owner was an earlier run of this job, requeued (perhaps onto another
    node), or
  - its heartbeat is older than STALE_SECONDS, whatever its host (a preempted or crashed node).
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import socket
import threading
import time
from pathlib import Path

LOCK = "pbf.lock"
HEARTBEAT_SECONDS = 30.0  # how often a live owner refreshes the lock file's mtime
STALE_SECONDS = 120.0  # a lock whose heartbeat is older than this is stale on any host


class LockHeld(RuntimeError):
    """Another live job owns the folder (bad input: exit code 2)."""


def _pid_alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # exists, owned by someone else
    return True


def _read_owner(fd: int) -> dict:
    os.lseek(fd, 0, os.SEEK_SET)
    raw = b""
    while chunk := os.read(fd, 4096):
        raw += chunk
    try:
        owner = json.loads(raw.decode("utf-8"))
        return owner if isinstance(owner, dict) else {}
    except (UnicodeDecodeError, ValueError):
        return {}


def _describe(owner: dict) -> str:
    job = f", Slurm job {owner['job_id']}" if owner.get("job_id") else ""
    return f"pid {owner.get('pid', '?')} on host {owner.get('host', '?')}{job}"


def _job_id() -> str | None:
    return os.environ.get("SLURM_JOB_ID") or None


class OutputLock:
    """Context manager: acquire() refuses with LockHeld, release() removes the file if ours."""

    def __init__(self, directory: Path, heartbeat: float = HEARTBEAT_SECONDS,
                 stale_after: float = STALE_SECONDS):
        self.path = Path(directory) / LOCK
        self.fd: int | None = None
        self.took_over: dict | None = None  # the stale owner replaced, if any
        self.heartbeat, self.stale_after = heartbeat, stale_after
        self._beating: tuple[threading.Event, threading.Thread] | None = None

    def acquire(self) -> "OutputLock":
        host = socket.gethostname()
        for _ in range(10):
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except OSError as e:
                    if e.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                        raise
                    raise LockHeld(self._held_message(_read_owner(fd))) from None
                # The file may have been removed (released) between our open and our flock.
                try:
                    same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
                except FileNotFoundError:
                    same = False
                if not same:
                    os.close(fd)
                    continue
                owner = _read_owner(fd)
                if owner:
                    mine = owner.get("pid") == os.getpid() and owner.get("host") == host
                    age = time.time() - os.fstat(fd).st_mtime
                    if not (mine or self._stale(owner, host, age)):
                        raise LockHeld(self._held_message(owner, age, owner.get("host") != host))
                    self.took_over = None if mine else owner
                text = json.dumps({"pid": os.getpid(), "host": host, "job_id": _job_id(),
                                   "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}) + "\n"
                os.ftruncate(fd, 0)
                os.lseek(fd, 0, os.SEEK_SET)
                os.write(fd, text.encode("utf-8"))
                os.fsync(fd)
            except BaseException:
                if fd is not None:
                    try:
                        os.close(fd)
                    except OSError:
                        pass
                raise
            self.fd = fd
            self._start_heartbeat()
            return self
        raise LockHeld(f"{self.path}: could not take the lock (it keeps changing hands)")

    def _stale(self, owner: dict, host: str, age: float) -> bool:
        if owner.get("host") == host and not _pid_alive(int(owner.get("pid", -1))):
            return True
        if owner.get("job_id") and str(owner.get("job_id")) == _job_id():
            return True
        return age > self.stale_after

    def _held_message(self, owner: dict, age: float = 0.0, other_host: bool = False) -> str:
        msg = (f"--out {self.path.parent}: in use by another pbf job ({_describe(owner)}; "
               f"lock file {self.path})")
        if other_host:
            msg += (f"; its heartbeat is {age:.0f} s old: if that job is no longer running, the "
                    f"lock is taken over once it is {self.stale_after:.0f} s old (or delete the "
                    f"lock file)")
        return msg

    def _start_heartbeat(self) -> None:
        stop, fd = threading.Event(), self.fd

        def beat() -> None:
            while not stop.wait(self.heartbeat):
                try:
                    os.utime(fd)
                except OSError:
                    pass

        thread = threading.Thread(target=beat, name="pbf-lock-heartbeat", daemon=True)
        thread.start()
        self._beating = (stop, thread)

    def release(self) -> None:
        if self._beating is not None:
            stop, thread = self._beating
            stop.set()
            thread.join()  # no utime() on a closed (perhaps reused) descriptor
            self._beating = None
        if self.fd is None:
            return
        try:
            if _read_owner(self.fd).get("pid") == os.getpid():
                self.path.unlink(missing_ok=True)
        except OSError:
            pass
        finally:
            os.close(self.fd)
            self.fd = None

    def __enter__(self) -> "OutputLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
