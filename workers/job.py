"""One job of the paper, apart from the arithmetic it shares with its pack-mates.

`JobParts(spec)` is what a job owns: its resolved spec, its seed streams, its network, link
generator, allocation policy (and, with `signals`, the recorder wrapping it) and learner
config, and the writing of its own `timeseries.parquet`, `signals.json` and `summary.json`
(its threshold shares are counted by its pack's allocation). The fleet engine
(`workers.pack.run_pack`) builds one per job, whether the pack holds one job or many, so a
job's files do not depend on what ran beside it.
"""

from __future__ import annotations

import functools
import os
import platform
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from tasks.paths import REPO_ROOT
from workers.job_spec import job_label, precision_on_device, resolve_spec


def job_seeds(seed: int) -> dict[str, int]:
    """Independent, reproducible seeds for each part of a job, derived from its seed
    (the network's is what `make_network` gets: figures redraw a job's exact p vector)."""
    parts = ("task", "network", "links", "policy", "learner")
    streams = np.random.SeedSequence(seed).spawn(len(parts))
    return {part: int(s.generate_state(1)[0]) for part, s in zip(parts, streams, strict=True)}


def policy_hyperparams(task: str, policy: str, overrides: dict[str, Any] | None) -> dict:
    """`policy`'s section of configs/policies/<task>.yaml with `overrides` on top."""
    from workers.allocation import load_task_hyperparams

    table = load_task_hyperparams(task)
    if policy not in table:
        raise ValueError(f"configs/policies/{task}.yaml has no section for policy {policy!r}")
    return {**table[policy], **(overrides or {})}


@functools.cache
def library_versions() -> dict[str, str]:
    """Versions of the code and of the libraries that decide the numbers, read once per
    process: what a process runs is the code it imported (and a pack's K jobs would
    otherwise each spend two git calls, about 16 ms, on the same answer)."""
    import mujoco
    import torch

    try:
        commit = subprocess.run(
            ["git", "-C", str(REPO_ROOT), "rev-parse", "HEAD"], capture_output=True,
            text=True, timeout=5, check=False,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(REPO_ROOT), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True, text=True, timeout=5, check=False,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit, dirty = "", ""
    from importlib.metadata import PackageNotFoundError, version

    try:
        fleetpipe_version = version("fleetpipe")
    except PackageNotFoundError:
        fleetpipe_version = "unknown"
    return {
        "fleetpipe": fleetpipe_version,
        "git_commit": commit + ("+dirty" if dirty else "") if commit else "unknown",
        "python": platform.python_version(),
        "numpy": np.__version__,
        "torch": torch.__version__,
        "mujoco": mujoco.__version__,
    }


def learner_config_of(spec: dict[str, Any]):
    """The `LearnerConfig` of a resolved spec: the task's, its `learner` overrides and its
    `precision` setting as it stands on its device (`precision_on_device`)."""
    from workers.learner_config import LearnerConfig

    precision = precision_on_device(spec["precision"], str(spec["device"]))
    return LearnerConfig.for_task(spec["task"], **(spec["overrides"] or {}).get("learner", {}),
                                  precision=precision)


class JobParts:
    """What one job is made of besides its physics and learner: the resolved spec (checked
    here, once, unless it is a `ResolvedSpec` already), its seed streams, network, link
    generator, allocation policy and learner config."""

    def __init__(self, spec: dict[str, Any]) -> None:
        from workers.allocation import Policy, make_policy, policy_info
        from workers.networks import make_network

        self.started = time.perf_counter()
        spec = resolve_spec(spec)
        # Read at the start: a long job must record the code it started with, not the commit
        # checked out when it ends (a sweep runs for hours while its repository moves on).
        self.versions = dict(library_versions())
        spec.setdefault("job_id", job_label(spec))
        self.spec = spec
        self.out_dir = Path(spec["out_dir"])
        self.out_dir.mkdir(parents=True, exist_ok=True)
        overrides = spec["overrides"] or {}
        n, steps = spec["n_robots"], spec["steps"]
        self.seeds = job_seeds(spec["seed"])
        self.network = make_network(spec["network"], n, seed=self.seeds["network"],
                                    total_steps=steps, data_dir=spec["data_dir"],
                                    **overrides.get("network_options", {}))
        self.link_rng = np.random.default_rng(self.seeds["links"])
        self.hyper = policy_hyperparams(spec["task"], spec["policy"],
                                        overrides.get("policy_params"))
        policy = make_policy(spec["policy"], self.hyper, n_robots=n,
                             n_humans=spec["n_humans"], initial_p=self.network.initial_p,
                             rng=np.random.default_rng(self.seeds["policy"]),
                             total_steps=steps)
        from workers.signal_log import SignalRecorder

        # With `signals`, the full distributions of the signals are recorded (signals.json);
        # every job's threshold shares (summary.json) are counted by its pack's allocation.
        self.policy = policy
        # What the pack calls to allocate: the policy, or the recorder wrapping it.
        self.allocator = SignalRecorder(policy, steps, n) if spec["signals"] else policy
        # Whether the policy must see every step's signals, even a step with no free human
        # (FT's running moments, the signal recorder); others are called only to decide.
        self.every_step = bool(spec["signals"]) or type(policy).observe is not Policy.observe
        self.uses_goal = policy_info(spec["policy"]).needs_goal_risk
        self.learner_config = learner_config_of(spec)

    def write_outputs(self, frame: pd.DataFrame, learner_config: dict, setup_s: float,
                      timing: dict[str, float], shares: dict[str, Any],
                      signals: dict | None = None,
                      pack: dict | None = None, replay: dict | None = None) -> dict[str, Any]:
        """Write timeseries.parquet (and signals.json) and summary.json atomically; returns
        the summary. `shares`: the job's threshold shares (`ThresholdShares.summary`);
        `signals`: the signals.json payload where the job's policy ran in another process
        (default: this one's); `pack`: the pack the job ran in (its jobs, threads and peak
        GPU memory in GiB); `replay`: what its critic replay holds at the end
        (`PackedLearner.replay_rows`)."""
        from tasks.atomic import write_json_atomic, write_parquet_atomic
        from workers.metrics import final_metrics

        spec = self.spec
        write_parquet_atomic(frame, self.out_dir / "timeseries.parquet")
        wall = time.perf_counter() - self.started
        summary = {
            "job_id": spec["job_id"],
            "spec": {k: v for k, v in spec.items() if k != "progress"},
            "policy_hyperparams": self.hyper,
            "learner_config": learner_config,
            # what the learner computed in: float32, tf32 or bfloat16 (the setting resolved)
            "precision": learner_config.get("precision_resolved"),
            "final": final_metrics(frame),
            "signal_shares": shares,
            "versions": self.versions,
            "host": platform.node(),
            "pid": os.getpid(),
            "setup_s": setup_s,
            "wall_time_s": wall,
            "timing_s": timing,
            "pack": pack,
            "replay": replay,
        }
        if spec["signals"]:
            if signals is None:
                signals = self.allocator.summary(self.hyper, spec["signals_at"])
            write_json_atomic(signals, self.out_dir / "signals.json")
        write_json_atomic(summary, self.out_dir / "summary.json")
        return summary
