"""Per-step fleet counters, their cumulative sums, RoHE, and atomic writers
(rules.md#step-8-logging).

The fleet loop calls `MetricsRecorder.record` once per step t = 0 .. T-1 for all of a pack's
jobs at once; `to_frame(job)` turns the preallocated columns into a job's timeseries (one row
per step), and `final_metrics` reads the last row into the summary. Counter meanings (all
counts over the whole fleet, per step):

- successes:       successes counted by the task this step (episodes or goals, per task)
- violations:      robots whose constraint violation was counted this step
- hard_resets:     hard resets started by a human this step
- idle:            robots idling (waiting for a human, or in a hard reset)
- human_effort:    humans holding a robot + failed attempts this step + humans blocked at the
                   start of the step (rules.md#human-effort)
- attempts:        connection attempts this step; failed_attempts: those that failed
- reward:          sum over all robots (idle ones included, rules.md#rohe-reward) of this
                   step's task reward (float)
- switches:        humans that moved to a different robot this step
- instabilities:   robots whose physics blew up this step (MuJoCo reset the world; the env
                   flags it violating, so it is also among `violations` unless it already
                   was); the last columns, after `rohe_reward`, so the earlier ones keep
                   their places

Derived columns:

- `cum_<counter>`: running sums up to and including step t.
- `rohe` = 100 * cum_successes / (1 + cum_human_effort): what the paper's tables report
  (rules.md#rohe).
- `rohe_reward`: the paper's Eq. 3 evaluated on the realised run,
  (N_human / N_robot) * cum_reward / (1 + cum_human_effort). Reading chosen: Eq. 3's
  numerator sum_i sum_t r(s_i^t, a_i^t) is the fleet reward summed over steps (our `reward`
  column is already the sum over robots), and its denominator sum_t |pi_A(...)|_F^2 (the number
  of human-robot allocations per step) is the human effort of rules.md#human-effort, the
  same denominator as `rohe`.
  The expectation over C is the run itself (one draw per seed; seeds are averaged later).
  The factor N_human / N_robot is applied when the recorder is given `n_humans` and
  `n_robots`; without them it is 1 (the unscaled ratio), and `rohe_reward_scale` says which.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

COUNTERS: tuple[str, ...] = (
    "successes", "violations", "hard_resets", "idle", "human_effort",
    "attempts", "failed_attempts", "reward", "switches",
)
INT_COUNTERS: tuple[str, ...] = tuple(c for c in COUNTERS if c != "reward")
# Counters appended after the derived columns (each with its cum_ column).
LATE_COUNTERS: tuple[str, ...] = ("instabilities",)
COLUMNS: tuple[str, ...] = (
    ("step",) + COUNTERS + tuple(f"cum_{c}" for c in COUNTERS) + ("rohe", "rohe_reward")
    + tuple(x for c in LATE_COUNTERS for x in (c, f"cum_{c}"))
)
# Fixed dtypes so that every job's Parquet file has the same schema.
DTYPES: dict[str, str] = {
    "step": "int64",
    **{c: "int64" for c in INT_COUNTERS},
    "reward": "float64",
    **{f"cum_{c}": "int64" for c in INT_COUNTERS},
    "cum_reward": "float64",
    "rohe": "float64",
    "rohe_reward": "float64",
    **{x: "int64" for c in LATE_COUNTERS for x in (c, f"cum_{c}")},
}


def rohe(cum_successes: np.ndarray | float, cum_human_effort: np.ndarray | float) -> np.ndarray:
    """RoHE = 100 * cumulative successes / (1 + cumulative human effort), elementwise."""
    return 100.0 * np.asarray(cum_successes, dtype=np.float64) / (
        1.0 + np.asarray(cum_human_effort, dtype=np.float64))


def rohe_reward(cum_reward: np.ndarray | float, cum_human_effort: np.ndarray | float,
                scale: float = 1.0) -> np.ndarray:
    """The paper's Eq. 3 on a realised run: scale * cumulative reward / (1 + cumulative effort),
    with scale = N_human / N_robot in the paper."""
    return scale * np.asarray(cum_reward, dtype=np.float64) / (
        1.0 + np.asarray(cum_human_effort, dtype=np.float64))


class MetricsError(ValueError):
    """Counters a `MetricsRecorder` refused: `failed` maps each job whose values were
    invalid to why (the other jobs' values were recorded)."""

    def __init__(self, failed: dict[int, str]) -> None:
        super().__init__("; ".join(failed.values()))
        self.failed = failed


class MetricsRecorder:
    """Preallocated per-step counters of `jobs` jobs, each a run of `total_steps` steps.

    Each job's steps must be recorded in order 0, 1, 2, ...; `to_frame(job)` returns the
    steps it has recorded so far. `n_humans` (one int, or one per job) and `n_robots`, when
    both given, set Eq. 3's factor N_human / N_robot for `rohe_reward` (else the factor
    is 1). A pack records all its jobs' step in one call; a job alone is `jobs=1`.
    """

    def __init__(self, total_steps: int, n_humans: int | Sequence[int] | None = None,
                 n_robots: int | None = None, jobs: int = 1) -> None:
        if int(total_steps) != total_steps or total_steps < 1:
            raise ValueError(f"total_steps must be a positive integer, got {total_steps!r}")
        if int(jobs) != jobs or jobs < 1:
            raise ValueError(f"jobs must be a positive integer, got {jobs!r}")
        if (n_humans is None) != (n_robots is None):
            raise ValueError("give both n_humans and n_robots (Eq. 3's N_human / N_robot), "
                             f"or neither; got n_humans={n_humans!r}, n_robots={n_robots!r}")
        humans = None if n_humans is None else np.broadcast_to(
            np.asarray(n_humans, dtype=np.int64), (jobs,))
        if n_robots is not None and (n_robots < 1 or humans.min() < 0):
            raise ValueError(f"need n_robots >= 1 and n_humans >= 0, got n_robots={n_robots!r}, "
                             f"n_humans={n_humans!r}")
        self.total_steps, self.jobs = int(total_steps), int(jobs)
        # (jobs,) float: N_human / N_robot per job, or 1.
        self._scale = (np.ones(self.jobs) if n_robots is None
                       else humans.astype(np.float64) / n_robots)
        self._columns: dict[str, np.ndarray] = {
            c: np.zeros((self.jobs, self.total_steps), dtype=DTYPES[c])
            for c in COUNTERS + LATE_COUNTERS
        }
        self._n = np.zeros(self.jobs, dtype=np.int64)  # steps recorded so far, per job

    @property
    def rohe_reward_scale(self) -> float:
        """Eq. 3's factor of job 0 (a job alone)."""
        return float(self._scale[0])

    def __len__(self) -> int:
        """Steps job 0 has recorded (a job alone: its steps)."""
        return int(self._n[0])

    def record(self, t: int, successes, violations, hard_resets, idle, human_effort,
               attempts, failed_attempts, reward, switches, instabilities=0,
               jobs: np.ndarray | None = None) -> None:
        """Store step t's fleet totals of the jobs `jobs` ((k,) indices; default all):
        each value a scalar or (k,), counts >= 0 and reward finite. A job whose values are
        invalid records nothing and the others record theirs; then `MetricsError` names
        the refused jobs."""
        jobs = np.arange(self.jobs) if jobs is None else np.asarray(jobs, dtype=np.int64)
        k = len(jobs)
        if np.any(self._n[jobs] != t):
            raise ValueError(f"steps must be recorded in order: expected t="
                             f"{int(self._n[jobs][self._n[jobs] != t][0])}, got t={t}")
        if t >= self.total_steps:
            raise ValueError(f"step t={t} is past total_steps={self.total_steps}")
        names = INT_COUNTERS + LATE_COUNTERS
        counts = np.stack([np.broadcast_to(np.asarray(v), (k,)) for v in (
            successes, violations, hard_resets, idle, human_effort, attempts,
            failed_attempts, switches, instabilities)])  # (9, k), in the order of `names`
        rewards = np.broadcast_to(np.asarray(reward, dtype=np.float64), (k,))
        bad_counts = (counts < 0) | (counts != np.floor(counts))
        bad = bad_counts.any(axis=0) | ~np.isfinite(rewards)
        good = jobs[~bad]
        for i, name in enumerate(names):
            self._columns[name][good, t] = counts[i, ~bad]
        self._columns["reward"][good, t] = rewards[~bad]
        self._n[good] += 1
        if bad.any():
            failed = {}
            for i in np.flatnonzero(bad):  # the refused jobs only: their messages
                where = f"job {int(jobs[i])}: " if self.jobs > 1 else ""
                c = np.flatnonzero(bad_counts[:, i])
                failed[int(jobs[i])] = (
                    f"{where}{names[c[0]]} must be a non-negative integer at step {t}, "
                    f"got {counts[c[0], i].item()!r}" if len(c) else
                    f"{where}reward must be finite at step {t}, got {rewards[i].item()!r}")
            raise MetricsError(failed)

    def to_frame(self, job: int = 0) -> pd.DataFrame:
        """Job `job`'s timeseries of the steps it recorded so far: columns `COLUMNS`,
        dtypes `DTYPES`."""
        n = int(self._n[job])
        data: dict[str, np.ndarray] = {"step": np.arange(n, dtype=np.int64)}
        for c in COUNTERS + LATE_COUNTERS:
            data[c] = self._columns[c][job, :n].copy()
        for c in COUNTERS + LATE_COUNTERS:
            data[f"cum_{c}"] = np.cumsum(data[c], dtype=DTYPES[c])
        data["rohe"] = rohe(data["cum_successes"], data["cum_human_effort"])
        data["rohe_reward"] = rohe_reward(data["cum_reward"], data["cum_human_effort"],
                                          float(self._scale[job]))
        frame = pd.DataFrame({c: data[c] for c in COLUMNS})
        return frame.astype(DTYPES)


def final_metrics(frame: pd.DataFrame) -> dict[str, float | int]:
    """The summary's `final` block from a timeseries frame: the last step's cumulative values
    (counts as int, rohe / reward values as float, so the dict is JSON-ready)."""
    missing = [c for c in COLUMNS if c not in frame.columns]
    if missing:
        raise ValueError(f"timeseries frame lacks columns {missing}; expected {list(COLUMNS)}")
    if len(frame) == 0:
        raise ValueError("timeseries frame is empty: no step was recorded")
    last = frame.iloc[-1]
    return {
        "rohe": float(last["rohe"]),
        "cumulative_success": int(last["cum_successes"]),
        "cumulative_human_effort": int(last["cum_human_effort"]),
        "cumulative_violations": int(last["cum_violations"]),
        "cumulative_hard_resets": int(last["cum_hard_resets"]),
        "cumulative_idle": int(last["cum_idle"]),
        "cumulative_reward": float(last["cum_reward"]),
        "rohe_reward": float(last["rohe_reward"]),
        "attempts": int(last["cum_attempts"]),
        "failed_attempts": int(last["cum_failed_attempts"]),
        "switches": int(last["cum_switches"]),
        "cumulative_instabilities": int(last["cum_instabilities"]),
    }
