"""How packs that share one GPU share it: in turns, or under CUDA's Multi-Process Service.

Processes on one GPU normally take turns on it (time slices): while one process's kernels
run, the others' wait, however few of the card's multiprocessors those kernels fill. Under
the Multi-Process Service (MPS) a control daemon funnels every client process's kernels
into one context, and kernels of different processes run side by side. A pack's kernels
are small (a 27-job update, a few thousand worlds of physics), so the packs `--pack auto`
runs four to a GPU may gain from it.

`gpu_sharing` is a run setting, not a job setting: it changes how fast packs run, never what
they compute (each process's kernels, and the order of its own, stay the same). "turns"
leaves the card as it is. "mps" starts a daemon for the processes this driver starts (the
local Ray's workers, or a bench's packs) and stops it at the end; where a daemon is already
running for this user (CUDA_MPS_PIPE_DIRECTORY set), it is used and left running. Where MPS
cannot start (no CUDA device, no `nvidia-cuda-mps-control`, the daemon or a client fails),
the packs run in turns, with a warning that says why: the sweep's work never waits on it.

"auto" (the default) is "mps" where the work learns on CUDA and the GPUs run no other
process, and "turns" otherwise, without a warning (`why` says which). The other processes
matter because an MPS server serves one user's processes: while it runs, another user's
CUDA work on its GPUs waits for it. Measured on an H100 (2026-12-25, docs/benchmarks.md):
four packs a GPU stepped 1.03-1.43x faster under MPS than in turns (the four tasks'
steps together: 1.19x).

Only the machine the driver runs on gets a daemon: on a Ray cluster, start one on each
node (`nvidia-cuda-mps-control -d`, with the same CUDA_MPS_PIPE_DIRECTORY in the workers'
environment).
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field

GPU_SHARING = ("auto", "turns", "mps")
CONTROL = "nvidia-cuda-mps-control"
# What lists the processes on the GPUs ("auto" starts no daemon beside another's work).
GPU_PROCESSES = ("nvidia-smi", "--query-compute-apps=pid", "--format=csv,noheader")
PIPE_ENV, LOG_ENV = "CUDA_MPS_PIPE_DIRECTORY", "CUDA_MPS_LOG_DIRECTORY"
# A CUDA client under the daemon, in a fresh process (this one may already hold a context):
# a daemon that starts but serves no client (another user's daemon, a card in exclusive mode
# without MPS support) is caught here, before any pack starts.
CLIENT_CHECK = ("import torch; assert torch.cuda.is_available(), 'no CUDA device'; "
                "torch.ones(1, device='cuda').sum().item()")
CLIENT_TIMEOUT_S = 90.0


def check_gpu_sharing(value: str) -> str:
    """The setting, checked: ValueError naming the valid values otherwise."""
    if value not in GPU_SHARING:
        raise ValueError(f"gpu sharing {value!r} is not one of: {', '.join(GPU_SHARING)}")
    return value


@dataclass
class GpuSharing:
    """`with GpuSharing("mps") as sharing:` (or `start()` ... `stop()`) runs its body under MPS
    where it starts (`sharing.used == "mps"`), in turns otherwise (`sharing.why` says why).
    On exit it stops a daemon it started and restores the environment. `cuda_work`: whether
    the work may learn on CUDA ("auto" starts nothing for work that does not)."""

    asked: str = "auto"
    cuda_work: bool = True
    used: str = "turns"
    why: str = ""
    started_daemon: bool = False
    _dirs: list[str] = field(default_factory=list)
    _saved_env: dict[str, str | None] = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_gpu_sharing(self.asked)

    def start(self) -> GpuSharing:
        """Start (or join) the daemon where "mps" (or "auto") is asked; `used` and `why` say
        how it went."""
        if self.asked == "auto" and not self.cuda_work:
            self.why = "no job learns on CUDA"
        elif self.asked in ("mps", "auto"):
            self.why = self._start(auto=self.asked == "auto")
            self.used = "mps" if not self.why else "turns"
        return self

    @property
    def declined(self) -> bool:
        """MPS was asked for by name and the packs take turns: worth a warning."""
        return self.asked == "mps" and self.used != "mps"

    def stop(self) -> None:
        """Stop a daemon `start` started and restore the environment (again: nothing)."""
        self._stop()

    def __enter__(self) -> GpuSharing:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def record(self) -> dict[str, str]:
        """What a sweep's manifest or a bench's JSON records."""
        return {"asked": self.asked, "used": self.used, "why": self.why}

    def _start(self, auto: bool = False) -> str:
        """Start (or join) the daemon; the reason it is not used, or "" when it is. `auto`:
        only on GPUs that run no other process."""
        if os.environ.get(PIPE_ENV):
            why = _client_fails(dict(os.environ))
            return f"the running MPS daemon at {os.environ[PIPE_ENV]} {why}" if why else ""
        control = shutil.which(CONTROL)
        if control is None:
            return f"{CONTROL} is not on PATH"
        if auto:
            others = _gpu_processes()
            if others:
                return (f"the GPUs run other processes ({others}), whose work an MPS "
                        "server would hold up; --gpu-sharing mps starts it anyway")
        # Short paths: the daemon's pipes are Unix sockets, whose paths are at most 107 bytes.
        pipe, log = tempfile.mkdtemp(prefix="fp-mps-"), tempfile.mkdtemp(prefix="fp-mpslog-")
        self._dirs = [pipe, log]
        env = {**os.environ, PIPE_ENV: pipe, LOG_ENV: log}
        try:
            started = subprocess.run([control, "-d"], env=env, stdin=subprocess.DEVNULL,
                                     capture_output=True, text=True, timeout=30)
        except (OSError, subprocess.TimeoutExpired) as e:
            self._remove_dirs()
            return f"the MPS daemon did not start ({type(e).__name__}: {e})"
        if started.returncode != 0:
            self._remove_dirs()
            return (f"the MPS daemon did not start (exit {started.returncode}: "
                    f"{(started.stderr or started.stdout).strip()[:200]})")
        self.started_daemon = True
        why = _client_fails(env)
        if why:
            self._stop()
            return f"a CUDA client under the MPS daemon {why}"
        for name, value in ((PIPE_ENV, pipe), (LOG_ENV, log)):
            self._saved_env[name] = os.environ.get(name)
            os.environ[name] = value  # for every process started from here on
        return ""

    def _stop(self) -> None:
        for name, value in self._saved_env.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value
        self._saved_env = {}
        if self.started_daemon:
            env = {**os.environ, PIPE_ENV: self._dirs[0], LOG_ENV: self._dirs[1]}
            try:
                subprocess.run([shutil.which(CONTROL) or CONTROL], input="quit\n", env=env,
                               capture_output=True, text=True, timeout=30)
            except (OSError, subprocess.TimeoutExpired):
                pass  # the daemon exits with its last client or the machine; nothing to keep
            self.started_daemon = False
        self._remove_dirs()

    def _remove_dirs(self) -> None:
        for d in self._dirs:
            shutil.rmtree(d, ignore_errors=True)
        self._dirs = []


def _gpu_processes() -> str:
    """The processes on the GPUs (their pids, comma-separated; "" for none), or why they could
    not be listed (taken as a reason not to start a daemon)."""
    try:
        listed = subprocess.run(GPU_PROCESSES, capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired) as e:
        return f"not listed: {type(e).__name__}"
    if listed.returncode != 0:
        return f"not listed: {GPU_PROCESSES[0]} exit {listed.returncode}"
    return ", ".join(line.strip() for line in listed.stdout.splitlines() if line.strip())


def _client_fails(env: dict[str, str]) -> str:
    """"" if a CUDA client runs under the daemon `env` points to, else what went wrong."""
    try:
        result = subprocess.run([sys.executable, "-c", CLIENT_CHECK], env=env,
                                capture_output=True, text=True, timeout=CLIENT_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        return f"did not answer a CUDA client within {CLIENT_TIMEOUT_S:g} s"
    if result.returncode == 0:
        return ""
    last = (result.stderr.strip().splitlines() or ["(no output)"])[-1]
    return f"failed a CUDA client: {last[:200]}"
