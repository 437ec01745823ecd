"""A single-host Slurm cluster for the tests: munged, slurmctld and one slurmd with 2 CPUs,
from a slurm.conf generated in a temporary folder, everything on localhost.

    with SlurmCluster(tmp) as cluster:   # started, and stopped at the end
        subprocess.run(["sbatch", ...], env=cluster.env)

`python tests/slurm_cluster.py` starts one, prints its `sinfo`, runs a one-line job through it
and stops it (a smoke test; `make slurm-test` runs the Slurm tests, which use this).
`python tests/slurm_cluster.py -- COMMAND...` runs COMMAND with SLURM_CONF pointing at the
cluster (sbatch, squeue and pbf submit use it), then stops the cluster.
Needs root (slurmd runs jobs as their submitting user) and the Debian packages slurm-wlm and
munge; `available()` says why not where they are missing.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

DAEMONS = ("munged", "mungekey", "slurmctld", "slurmd", "sbatch", "squeue", "scontrol", "sinfo")


def available() -> str | None:
    """None if a cluster can be started here, else the reason it cannot."""
    missing = [d for d in DAEMONS if not shutil.which(d, path=os.environ.get("PATH", "") +
                                                      ":/usr/sbin:/sbin")]
    if missing:
        return (f"Slurm/munge not installed (no {', '.join(missing)}): apt-get install "
                f"slurm-wlm munge")
    if os.geteuid() != 0:
        return "starting slurmd needs root"
    return None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _sbin(name: str) -> str:
    return shutil.which(name, path=os.environ.get("PATH", "") + ":/usr/sbin:/sbin") or name


class SlurmCluster:
    def __init__(self, root: Path | None = None, cpus: int = 2):
        self.root = Path(root or tempfile.mkdtemp(prefix="pbf-slurm-"))
        self.cpus = cpus
        self.conf = self.root / "slurm.conf"
        self.socket = self.root / "munge" / "munge.socket"
        self.env = {**os.environ, "SLURM_CONF": str(self.conf)}
        self.pids: list[int] = []

    # ------------------------------------------------------------------ start
    def start(self) -> "SlurmCluster":
        for d in ("munge", "state", "spool", "log"):
            (self.root / d).mkdir(parents=True, exist_ok=True)
        os.chmod(self.root / "munge", 0o700)
        key = self.root / "munge" / "munge.key"
        subprocess.run([_sbin("mungekey"), "--create", f"--keyfile={key}"], check=True,
                       capture_output=True)
        os.chmod(key, 0o400)
        m = self.root / "munge"
        subprocess.run([_sbin("munged"), "--force", f"--socket={self.socket}",
                        f"--key-file={key}", f"--pid-file={m / 'munged.pid'}",
                        f"--log-file={m / 'munged.log'}", f"--seed-file={m / 'munged.seed'}"],
                       check=True, capture_output=True)
        self.pids.append(self._pid(m / "munged.pid"))
        self._write_conf()
        subprocess.run([_sbin("slurmctld"), "-i"], env=self.env, check=True, capture_output=True)
        self.pids.append(self._pid(self.root / "slurmctld.pid"))
        subprocess.run([_sbin("slurmd"), "-N", "localhost"], env=self.env, check=True,
                       capture_output=True)
        self.pids.append(self._pid(self.root / "slurmd.pid"))
        self._wait_idle()
        return self

    def _write_conf(self) -> None:
        r = self.root
        mem = (os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")) // 2**20 // 2
        self.conf.write_text(f"""\
ClusterName=pbftest
SlurmctldHost=localhost(127.0.0.1)
SlurmctldPort={_free_port()}
SlurmdPort={_free_port()}
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket={self.socket}
StateSaveLocation={r / 'state'}
SlurmdSpoolDir={r / 'spool'}
SlurmctldPidFile={r / 'slurmctld.pid'}
SlurmdPidFile={r / 'slurmd.pid'}
SlurmctldLogFile={r / 'log' / 'slurmctld.log'}
SlurmdLogFile={r / 'log' / 'slurmd.log'}
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
SchedulerType=sched/backfill
SchedulerParameters=sched_interval=1,bf_interval=1
MpiDefault=none
SwitchType=switch/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
ReturnToService=2
JobRequeue=1
MinJobAge=3600
KillWait=10
InactiveLimit=0
SlurmctldTimeout=30
SlurmdTimeout=30
NodeName=localhost NodeAddr=127.0.0.1 CPUs={self.cpus} RealMemory={mem} State=UNKNOWN
PartitionName=debug Nodes=localhost Default=YES MaxTime=INFINITE State=UP OverSubscribe=NO
""")

    @staticmethod
    def _pid(path: Path, timeout: float = 10.0) -> int:
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            try:
                text = path.read_text().strip()
                if text:
                    return int(text)
            except (OSError, ValueError):
                pass
            time.sleep(0.05)
        raise RuntimeError(f"{path} did not appear: the daemon did not start")

    def _wait_idle(self, timeout: float = 60.0) -> None:
        t0 = time.monotonic()
        state = ""
        while time.monotonic() - t0 < timeout:
            p = subprocess.run(["sinfo", "-h", "-N", "-o", "%T"], env=self.env,
                               capture_output=True, text=True)
            state = p.stdout.strip()
            if p.returncode == 0 and state.startswith("idle"):
                return
            time.sleep(0.2)
        raise RuntimeError(f"the Slurm node did not become idle (state {state!r}); see "
                           f"{self.root / 'log'}")

    # ------------------------------------------------------------------ use
    def run(self, *args: str, check: bool = True) -> subprocess.CompletedProcess:
        return subprocess.run(list(args), env=self.env, capture_output=True, text=True,
                              check=check)

    def wait_jobs_gone(self, job_ids, timeout: float = 600.0) -> dict[str, str]:
        """Wait until none of the jobs is pending or running; job id -> final state."""
        ids = [str(j) for j in job_ids]
        t0 = time.monotonic()
        while True:
            states = self.states(ids)
            if all(s not in ("PENDING", "RUNNING", "CONFIGURING", "COMPLETING", "REQUEUED",
                             "REQUEUE_HOLD", "RESIZING", "SUSPENDED", "")
                   for s in states.values()):
                return states
            if time.monotonic() - t0 > timeout:
                raise TimeoutError(f"Slurm jobs still active after {timeout} s: {states}")
            time.sleep(0.3)

    def states(self, job_ids) -> dict[str, str]:
        out = {}
        for j in job_ids:
            p = self.run("scontrol", "show", "job", "-o", str(j), check=False)
            fields = dict(kv.split("=", 1) for kv in p.stdout.split() if "=" in kv)
            out[str(j)] = fields.get("JobState", "")
        return out

    def job(self, job_id) -> dict[str, str]:
        p = self.run("scontrol", "show", "job", "-o", str(job_id), check=False)
        return dict(kv.split("=", 1) for kv in p.stdout.split() if "=" in kv)

    # ------------------------------------------------------------------ stop
    def stop(self) -> None:
        for pid in reversed(self.pids):  # slurmd, slurmctld, munged: each by its own pid
            try:
                os.kill(pid, signal.SIGTERM)
            except ProcessLookupError:
                continue
            for _ in range(100):
                try:
                    os.kill(pid, 0)
                except ProcessLookupError:
                    break
                time.sleep(0.05)
            else:
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
        self.pids = []

    def __enter__(self) -> "SlurmCluster":
        try:
            return self.start()
        except BaseException:
            self.stop()
            raise

    def __exit__(self, *exc) -> None:
        self.stop()


if __name__ == "__main__":
    why = available()
    if why:
        sys.exit(f"cannot start a Slurm cluster here: {why}")
    if "--" in sys.argv:
        command = sys.argv[sys.argv.index("--") + 1:]
        with SlurmCluster() as c:
            sys.exit(subprocess.run(command, env=c.env).returncode)
    with SlurmCluster() as c:
        print(c.run("sinfo").stdout, end="")
        jid = c.run("sbatch", "--parsable", f"--output={c.root}/hello.out", "--wrap",
                    "echo hello from $SLURM_JOB_ID on $(hostname)").stdout.strip()
        print("job", jid, c.wait_jobs_gone([jid]))
        print((c.root / "hello.out").read_text(), end="")
