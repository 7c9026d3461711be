"""Per-step fleet counters, their cumulative sums, RoHE, and atomic writers
(rules.md#step-8-logging).

The fleet loop calls `MetricsRecorder.record` once per step t = 0 .. T-1; `to_frame` turns the
preallocated columns into the job's timeseries (one row per step), and `final_metrics` reads the
last row into the summary. Counter meanings (all counts over the whole fleet, per step):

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


class MetricsRecorder:
    """Preallocated per-step counters for a run of `total_steps` steps.

    Steps must be recorded in order 0, 1, 2, ...; `to_frame` returns the steps recorded so far.
    `n_humans` and `n_robots`, when both given, set Eq. 3's factor N_human / N_robot for
    `rohe_reward` (else the factor is 1).
    """

    def __init__(self, total_steps: int, n_humans: int | None = None,
                 n_robots: int | None = None) -> None:
        if int(total_steps) != total_steps or total_steps < 1:
            raise ValueError(f"total_steps must be a positive integer, got {total_steps!r}")
        if (n_humans is None) != (n_robots is None):
            raise ValueError("give both n_humans and n_robots (Eq. 3's N_human / N_robot), "
                             f"or neither; got n_humans={n_humans!r}, n_robots={n_robots!r}")
        if n_robots is not None and (n_robots < 1 or n_humans < 0):
            raise ValueError(f"need n_robots >= 1 and n_humans >= 0, got n_robots={n_robots!r}, "
                             f"n_humans={n_humans!r}")
        self.total_steps = int(total_steps)
        self.rohe_reward_scale = 1.0 if n_robots is None else n_humans / n_robots
        self._columns: dict[str, np.ndarray] = {
            c: np.zeros(self.total_steps, dtype=DTYPES[c]) for c in COUNTERS + LATE_COUNTERS
        }
        self._n = 0  # steps recorded so far

    def __len__(self) -> int:
        return self._n

    def record(self, t: int, successes: int, violations: int, hard_resets: int, idle: int,
               human_effort: int, attempts: int, failed_attempts: int, reward: float,
               switches: int, instabilities: int = 0) -> None:
        """Store step t's fleet totals (counts >= 0; reward any finite float)."""
        if t != self._n:
            raise ValueError(f"steps must be recorded in order: expected t={self._n}, got t={t}")
        if t >= self.total_steps:
            raise ValueError(f"step t={t} is past total_steps={self.total_steps}")
        values = (successes, violations, hard_resets, idle, human_effort, attempts,
                  failed_attempts, switches, instabilities)
        for name, value in zip(INT_COUNTERS + LATE_COUNTERS, values, strict=True):
            if value < 0 or int(value) != value:
                raise ValueError(f"{name} must be a non-negative integer at step {t}, "
                                 f"got {value!r}")
            self._columns[name][t] = value
        if not np.isfinite(reward):
            raise ValueError(f"reward must be finite at step {t}, got {reward!r}")
        self._columns["reward"][t] = reward
        self._n += 1

    def to_frame(self) -> pd.DataFrame:
        """The timeseries of the steps recorded so far: columns `COLUMNS`, dtypes `DTYPES`."""
        n = self._n
        data: dict[str, np.ndarray] = {"step": np.arange(n, dtype=np.int64)}
        for c in COUNTERS + LATE_COUNTERS:
            data[c] = self._columns[c][:n].copy()
        for c in COUNTERS + LATE_COUNTERS:
            data[f"cum_{c}"] = np.cumsum(data[c], dtype=DTYPES[c])
        data["rohe"] = rohe(data["cum_successes"], data["cum_human_effort"])
        data["rohe_reward"] = rohe_reward(data["cum_reward"], data["cum_human_effort"],
                                          self.rohe_reward_scale)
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
