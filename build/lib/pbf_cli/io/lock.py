"""DIR/pbf.lock: one job per output folder.

The lock file names its owner (pid and host) for people and for other hosts; on this host the
owner also holds an flock() on it for as long as it lives, so two jobs racing for a stale lock
cannot both win. A lock left by a dead process on this host is taken over; a lock from another
host cannot be checked and is refused (delete it by hand if that job is gone).
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import socket
import time
from pathlib import Path

LOCK = "pbf.lock"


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
    return f"pid {owner.get('pid', '?')} on host {owner.get('host', '?')}"


class OutputLock:
    """Context manager: acquire() refuses with LockHeld, release() removes the file if ours."""

    def __init__(self, directory: Path):
        self.path = Path(directory) / LOCK
        self.fd: int | None = None
        self.took_over: dict | None = None  # the stale owner replaced, if any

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
                    if owner.get("host") != host and not mine:
                        raise LockHeld(self._held_message(owner, other_host=True))
                    if not mine and _pid_alive(int(owner.get("pid", -1))):
                        raise LockHeld(self._held_message(owner))
                    self.took_over = None if mine else owner
                text = json.dumps({"pid": os.getpid(), "host": host,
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
            return self
        raise LockHeld(f"{self.path}: could not take the lock (it keeps changing hands)")

    def _held_message(self, owner: dict, other_host: bool = False) -> str:
        msg = f"--out {self.path.parent}: in use by another pbf job ({_describe(owner)}; lock file {self.path})"
        if other_host:
            msg += "; if that job is no longer running, delete the lock file"
        return msg

    def release(self) -> None:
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
