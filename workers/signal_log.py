"""What the allocators see over a job: the distribution of the robots' signals.

The paper's thresholds (configs/policies/<task>.yaml, Table 2) were tuned on Isaac Gym's
signals; ours have other scales. `SignalRecorder` wraps a job's allocation policy, keeps the
uncertainty u, risk r and (FT) goal risk g of every non-violating robot at every step, and
`summary` reports their quantiles next to the share of robot-steps above each of the job's
thresholds, so that thresholds can be set from measured quantiles (`fleetpipe job
--signals`). Violating robots are left out: the thresholds are meant for robots that are
still acting (fd/n_fd rank violating robots by the flag first; fe and asa/n_asa still read
their u and r).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from workers.allocation.signals import StepSignals

QUANTILES = (0.5, 0.9, 0.99)
# Hyperparameter -> the signal it thresholds (rules.md#policies). FT's `thresh` acts on a
# combined z-score, not on one signal, so it is not listed.
THRESHOLD_SIGNALS = {"u_thresh": "uncertainty", "r_thresh": "risk"}


class ThresholdShares:
    """For K jobs, how often each job's signals pass each of its thresholds: the count of
    non-violating robot-steps whose signal passes, over all non-violating robot-steps.

    Thresholds: u_thresh on the uncertainty and r_thresh on the risk (kept at or above:
    the policies set x < thresh to 0), read from each job's policy hyperparameters, and
    FT's `thresh` on its combined z-score (kept strictly above: z <= thresh becomes 0),
    counted by `count_z` once the policy has observed the step. `count` takes every job of
    a step in one call: one comparison per threshold over the (k, N) signals, no loop over
    jobs or robots. Memory: two integers per job and threshold; `summary(j)` goes into job
    j's summary.json.
    """

    def __init__(self, hyperparams: Sequence[dict[str, Any] | None],
                 combined_z: Sequence[bool]) -> None:
        """hyperparams: each job's policy hyperparameters; combined_z: whether the job's
        policy has FT's combined z-score (its `thresh` is then counted)."""
        hypers = [h or {} for h in hyperparams]
        self.k = len(hypers)
        self.values: dict[str, np.ndarray] = {}  # key -> (K,) float64, NaN: the job has none
        for key in (*THRESHOLD_SIGNALS, "thresh"):
            values = np.array([float(h[key]) if key in h and (key != "thresh" or z)
                               else np.nan for h, z in zip(hypers, combined_z, strict=True)])
            if (~np.isnan(values)).any():
                self.values[key] = values
        self.passing = {key: np.zeros(self.k, dtype=np.int64) for key in self.values}
        # (K,) bool: the jobs whose combined z-score is counted (`count_z`).
        self.counts_z = (~np.isnan(self.values["thresh"]) if "thresh" in self.values
                         else np.zeros(self.k, dtype=bool))
        self.robot_steps = np.zeros(self.k, dtype=np.int64)

    def count(self, jobs: np.ndarray, violating: np.ndarray,
              signals: dict[str, np.ndarray]) -> None:
        """One step of the jobs `jobs` ((k,) indices): violating (k, N) bool and signals
        {"uncertainty": (k, N), "risk": (k, N)}, job j's robots in row j."""
        ok = ~violating
        self.robot_steps[jobs] += ok.sum(axis=1)
        for key, signal in THRESHOLD_SIGNALS.items():
            if key in self.values:
                x = np.asarray(signals[signal], dtype=np.float64)
                # A job without this threshold compares against NaN: never counted.
                passing = (x >= self.values[key][jobs, None]) & ok
                self.passing[key][jobs] += passing.sum(axis=1)

    def count_z(self, job: int, z: np.ndarray, violating: np.ndarray) -> None:
        """Job `job`'s combined z-scores of this step (N,) against its `thresh`."""
        self.passing["thresh"][job] += int(np.count_nonzero(
            (z > self.values["thresh"][job]) & ~violating))

    def summary(self, job: int) -> dict[str, Any]:
        """Job `job`'s {threshold name: {value, signal, rule, share, robot_steps}}: share =
        passing non-violating robot-steps / all non-violating robot-steps (0 when there
        were none)."""
        out = {}
        steps = int(self.robot_steps[job])
        for key, values in self.values.items():
            if np.isnan(values[job]):
                continue
            is_z = key == "thresh"
            count = int(self.passing[key][job])
            out[key] = {"value": float(values[job]),
                        "signal": "combined_z" if is_z else THRESHOLD_SIGNALS[key],
                        "rule": ">" if is_z else ">=",
                        "share": count / steps if steps else 0.0,
                        "robot_steps": steps}
        return out


class SignalRecorder:
    """An allocation policy that records the signals, then lets `policy` allocate.

    Memory: three float32 arrays of (steps, n_robots), 12 bytes per robot-step.
    """

    def __init__(self, policy: Any, steps: int, n_robots: int) -> None:
        self.policy = policy
        shape = (steps, n_robots)
        self.values = {name: np.full(shape, np.nan, dtype=np.float32)
                       for name in ("uncertainty", "risk", "goal_risk")}
        self.steps_seen = 0

    def allocate(self, signals: StepSignals, assignment: Any, connect: Any) -> None:
        ok = ~np.asarray(signals.violating, dtype=bool)
        t = signals.t
        for name in self.values:
            value = getattr(signals, name)
            if value is not None:
                self.values[name][t, ok] = np.asarray(value, dtype=np.float32)[ok]
        self.steps_seen = max(self.steps_seen, t + 1)
        self.policy.allocate(signals, assignment, connect)

    def summary(self, hyperparams: dict[str, Any] | None = None,
                at: dict[str, list[float]] | None = None) -> dict[str, Any]:
        """{signal: {count, mean, q50, q90, q99, max}} for the signals that were given,
        {threshold name: {value, signal, share_above}} for the job's thresholds, and with
        `at` ({signal: [values]}, e.g. other configs' thresholds) {signal: {value: share at
        or above}} under "at"."""
        out: dict[str, Any] = {"signals": {}, "thresholds": {}}
        for name, array in self.values.items():
            v = array[:self.steps_seen].ravel()
            v = v[~np.isnan(v)].astype(np.float64)
            if v.size == 0:
                continue
            stats = {"count": int(v.size), "mean": float(v.mean()), "max": float(v.max())}
            stats.update({f"q{round(q * 100)}": float(np.quantile(v, q)) for q in QUANTILES})
            out["signals"][name] = stats
        for key, signal in THRESHOLD_SIGNALS.items():
            if hyperparams and key in hyperparams and signal in out["signals"]:
                v = self.values[signal][:self.steps_seen].ravel()
                v = v[~np.isnan(v)].astype(np.float64)
                value = float(hyperparams[key])
                # The policies keep a signal at or above its threshold (x < thresh -> 0).
                out["thresholds"][key] = {"value": value, "signal": signal,
                                          "share_above": float((v >= value).mean())}
        for signal, values in (at or {}).items():
            if signal not in self.values:
                raise ValueError(f"signals at: unknown signal {signal!r}; valid: "
                                 f"{', '.join(self.values)}")
            v = self.values[signal][:self.steps_seen].ravel()
            v = v[~np.isnan(v)].astype(np.float64)
            if v.size:
                out.setdefault("at", {})[signal] = {
                    f"{float(x):g}": float((v >= float(x)).mean()) for x in values}
        return out


def format_summary(summary: dict[str, Any]) -> str:
    """A small text table of `SignalRecorder.summary`."""
    lines = [f"{'signal':<12}{'q50':>10}{'q90':>10}{'q99':>10}{'max':>10}{'mean':>10}"]
    for name, s in summary["signals"].items():
        lines.append(f"{name:<12}{s['q50']:>10.4g}{s['q90']:>10.4g}{s['q99']:>10.4g}"
                     f"{s['max']:>10.4g}{s['mean']:>10.4g}")
    for key, th in summary["thresholds"].items():
        lines.append(f"{key} = {th['value']:g}: {th['share_above']:.2%} of robot-steps have "
                     f"{th['signal']} at or above it")
    for signal, shares in summary.get("at", {}).items():
        for value, share in shares.items():
            lines.append(f"{signal} >= {value}: {share:.2%} of robot-steps")
    return "\n".join(lines)
