"""Learning quality in each learner precision against float32 (`fleetpipe bench precision`).

On CUDA the learner's matmuls may run in TF32 or bfloat16 (rules.md#learner-precision),
on the condition that what the fleet learns does not change. "Does not change" is measured
against the one yardstick a single run has: how much the same learner moves when only its
seed changes. For one task and each precision P, from the same seeds and data:

1. **The learner.** A job's start (BC pretraining on the task's pretraining pairs, the
   critic's pretraining on its noisy-expert transitions), then `updates` fleet steps of
   learning (`Learner.update`, every step `labels` new expert labels and `transitions`
   noisy transitions, as a fleet's humans and robots add them). On held-out expert pairs
   (other episodes than the training pairs) it reports the BC loss (the mean squared error
   of the ensemble mean in half-range units), the uncertainty and the risk (at the
   learner's own actions): their 50/90/99% quantiles, and against float32 of the same seed
   the mean action difference and the Kolmogorov-Smirnov distance of both signals.
   float32 of the second seed against the first gives the seed spread.
2. **A job** (`job_steps` > 0): one fleet job per precision and seed (`workers.fleet.
   run_job`), its cumulative success, human effort and RoHE, the same yardstick (float32's
   seeds) beside them.

A precision's change is "within the seed spread" where each of its distances to float32
(KS of uncertainty and of risk, the BC loss difference) is at most float32's seed-to-seed
one. With two seeds that spread is one draw: the bench says where a precision is clearly
worse, not that two precisions are equal.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

QUANTILES = (0.5, 0.9, 0.99)


def ks_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Two-sample Kolmogorov-Smirnov statistic: the largest gap between the empirical CDFs
    of samples a and b (1-D; 0 for equal samples, at most 1)."""
    a, b = np.sort(np.asarray(a, dtype=np.float64)), np.sort(np.asarray(b, dtype=np.float64))
    if not a.size or not b.size:
        raise ValueError("ks_distance needs two non-empty samples")
    grid = np.concatenate([a, b])
    cdf_a = np.searchsorted(a, grid, side="right") / a.size
    cdf_b = np.searchsorted(b, grid, side="right") / b.size
    return float(np.max(np.abs(cdf_a - cdf_b)))


def train_learner(task: str, precision: str, seed: int, device: str, updates: int,
                  labels: int, transitions: int, overrides: dict | None = None):
    """The task's learner (its `LearnerConfig` with the `overrides`, in `precision`
    on `device`) after a job's pretraining and `updates` fleet steps of learning on fixed
    data (expert labels of seed 2, the noisy transitions in turn); returns (learner,
    seconds)."""
    from tasks.base import task_class
    from tasks.demos import noisy_transitions, pretraining_pairs
    from workers.learner import Learner, LearnerConfig

    t = task_class(task)()
    cfg = LearnerConfig.for_task(task, precision=precision, **(overrides or {}))
    started = time.perf_counter()
    model = Learner(t.obs_dim, t.act_dim, t.action_low, t.action_high, cfg, device=device,
                    seed=seed)
    model.pretrain(*pretraining_pairs(task, cfg.pretrain_pairs))
    noisy = noisy_transitions(task)
    model.pretrain_critic(*noisy)
    if updates:
        more_obs, more_act = pretraining_pairs(task, max(labels * updates, 2), seed=2)
        n = len(noisy.obs)
        for step in range(updates):
            rows = slice(step * labels, (step + 1) * labels)
            model.add_human_data(more_obs[rows], more_act[rows])
            pick = (np.arange(transitions) + step * transitions) % n
            model.add_transitions(*(x[pick] for x in noisy))
            model.update()
    if device.startswith("cuda"):
        import torch

        torch.cuda.synchronize()
    return model, time.perf_counter() - started


def half_range(task: str) -> np.ndarray:
    """(A,) half the width of the task's action range (the unit of actions' errors)."""
    from tasks.base import task_class

    t = task_class(task)()
    return (np.asarray(t.action_high, np.float64) - np.asarray(t.action_low, np.float64)) / 2


def learner_outputs(model, obs: np.ndarray, act: np.ndarray, half: np.ndarray
                    ) -> dict[str, np.ndarray]:
    """The `Learner` at held-out pairs obs (k, D), act (k, A): its actions, uncertainty and
    risk, and each pair's squared error in half-range units (`half` (A,); mean over action
    dims)."""
    actions, uncertainty = model.act(obs)
    error = (((actions.astype(np.float64) - act) / half) ** 2).mean(axis=1)
    return {"actions": actions, "uncertainty": uncertainty,
            "risk": model.risk(obs, actions), "error": error}


def _summary(out: dict[str, np.ndarray]) -> dict[str, Any]:
    q = lambda x: [float(v) for v in np.quantile(x, QUANTILES)]  # noqa: E731
    return {"bc_loss": float(out["error"].mean()), "uncertainty_q": q(out["uncertainty"]),
            "risk_q": q(out["risk"])}


def _distance(out: dict[str, np.ndarray], ref: dict[str, np.ndarray], half: np.ndarray
              ) -> dict[str, float]:
    return {"action_diff": float(np.mean(np.abs(out["actions"] - ref["actions"]) / half)),
            "ks_uncertainty": ks_distance(out["uncertainty"], ref["uncertainty"]),
            "ks_risk": ks_distance(out["risk"], ref["risk"]),
            "bc_loss_diff": float(abs(out["error"].mean() - ref["error"].mean()))}


def within_spread(distance: dict[str, float], spread: dict[str, float]) -> bool:
    """Whether each of a precision's distances to float32 (KS of the two signals, the BC
    loss difference) is at most float32's seed-to-seed one."""
    return all(distance[k] <= spread[k] for k in ("ks_uncertainty", "ks_risk", "bc_loss_diff"))


def measure_learners(task: str, device: str, precisions: list[str], seeds: list[int],
                     updates: int = 200, labels: int = 5, transitions: int = 100,
                     held_out: int = 2000, overrides: dict | None = None,
                     on_row: Callable[[dict], None] | None = None) -> dict[str, Any]:
    """Part 1 of the module docstring: {rows: [{precision, seed, seconds, bc_loss,
    uncertainty_q, risk_q, vs_float32: distances or None}], spread: float32's second seed
    against its first (None with one seed), within_spread: {precision: bool}};
    `on_row(row)` as each learner is measured (a run cut short keeps those)."""
    from tasks.demos import pretraining_pairs

    obs, act = pretraining_pairs(task, held_out, seed=1)  # other episodes than seed 0's
    outputs: dict[tuple[str, int], dict[str, np.ndarray]] = {}
    rows = []
    half = half_range(task)
    for precision in ["float32"] + [p for p in precisions if p != "float32"]:
        for seed in seeds:
            model, seconds = train_learner(task, precision, seed, device, updates, labels,
                                           transitions, overrides)
            trained = model.updates_done // max(model.config.iters_per_step, 1)
            out = outputs[precision, seed] = learner_outputs(model, obs, act, half)
            rows.append({"precision": precision, "resolved": model.precision,
                         "seed": seed, "seconds": seconds, **_summary(out)})
            if on_row is not None:
                on_row(rows[-1])
    for row in rows:
        ref = outputs["float32", row["seed"]]
        row["vs_float32"] = (None if row["precision"] == "float32" else
                             _distance(outputs[row["precision"], row["seed"]], ref, half))
    spread = (_distance(outputs["float32", seeds[1]], outputs["float32", seeds[0]], half)
              if len(seeds) > 1 else None)
    verdicts = {}
    if spread is not None:
        for p in precisions:
            if p != "float32":
                verdicts[p] = all(within_spread(r["vs_float32"], spread) for r in rows
                                  if r["precision"] == p)
    return {"task": task, "device": device, "seeds": seeds, "updates": updates,
            "labels": labels, "trained_updates": trained, "held_out": held_out,
            "rows": rows, "spread": spread, "within_spread": verdicts}


def measure_jobs(task: str, device: str, backend: str, precisions: list[str],
                 seeds: list[int], steps: int, robots: int, humans: int, policy: str,
                 network: str, overrides: dict | None = None,
                 on_row: Callable[[dict], None] | None = None) -> list[dict[str, Any]]:
    """Part 2: one job per precision and seed (the learner `overrides` in its spec);
    [{precision, resolved, seed, successes, effort, rohe, seconds}] (float32 first);
    `on_row(row)` as each job ends."""
    import tempfile

    from workers.fleet import run_job

    rows = []
    for precision in ["float32"] + [p for p in precisions if p != "float32"]:
        for seed in seeds:
            with tempfile.TemporaryDirectory() as out:
                started = time.perf_counter()
                summary = run_job({"task": task, "network": network, "policy": policy,
                                   "seed": seed, "n_robots": robots, "n_humans": humans,
                                   "steps": steps, "device": device, "backend": backend,
                                   "precision": precision, "out_dir": out,
                                   "progress": False,
                                   "overrides": {"learner": dict(overrides or {})}})
                seconds = time.perf_counter() - started
            m = summary["final"]
            rows.append({"precision": precision, "resolved": summary["precision"],
                         "seed": seed, "successes": m["cumulative_success"],
                         "effort": m["cumulative_human_effort"], "rohe": m["rohe"],
                         "seconds": seconds})
            if on_row is not None:
                on_row(rows[-1])
    return rows


def run(tasks: list[str], device: str, precisions: list[str], seeds: list[int],
        updates: int, held_out: int, job_steps: int, job_robots: int, job_humans: int,
        job_policy: str, job_network: str, backend: str, json_out: bool,
        overrides: dict | None = None, labels: int = 5) -> list[dict]:
    """Both parts for each task (`overrides`: LearnerConfig fields for both); prints a
    table per task, or with `json_out` a JSON line per learner and job as it ends ({task,
    part: learner | job, ...}) and one JSON object per task."""
    import json

    def row_printer(task: str, part: str) -> Callable[[dict], None] | None:
        if not json_out:
            return None
        return lambda row: print(json.dumps({"task": task, "part": part, **row}), flush=True)

    results = []
    for task in tasks:
        result = measure_learners(task, device, precisions, seeds, updates, labels=labels,
                                  held_out=held_out, overrides=overrides,
                                  on_row=row_printer(task, "learner"))
        result["learner_overrides"] = dict(overrides or {})
        if job_steps:
            result["jobs"] = measure_jobs(task, device, backend, precisions, seeds,
                                          job_steps, job_robots, job_humans, job_policy,
                                          job_network, overrides,
                                          on_row=row_printer(task, "job"))
            result["job_settings"] = {"steps": job_steps, "robots": job_robots,
                                      "humans": job_humans, "policy": job_policy,
                                      "network": job_network, "backend": backend}
        results.append(result)
        if json_out:
            print(json.dumps(result), flush=True)
        else:
            print_result(result)
    return results


def print_result(result: dict[str, Any]) -> None:
    from pipeline.bench import print_table

    fmt_q = lambda qs: " / ".join(f"{v:.4g}" for v in qs)  # noqa: E731

    def dist(d: dict | None) -> tuple[str, ...]:
        if d is None:
            return ("-", "-", "-")
        return (f"{d['action_diff']:.2e}", f"{d['ks_uncertainty']:.3f}", f"{d['ks_risk']:.3f}")

    rows = [(r["precision"], str(r["seed"]), f"{r['bc_loss']:.5f}",
             fmt_q(r["uncertainty_q"]), fmt_q(r["risk_q"]), *dist(r["vs_float32"]),
             f"{r['seconds']:.1f}") for r in result["rows"]]
    notes = [f"{result['held_out']} held-out expert pairs (other episodes); each learner "
             f"pretrained as a job starts, then {result['updates']} fleet steps of "
             f"learning ({result['labels']} labels a step; the learner trained on "
             f"{result['trained_updates']} of them, past its gate); "
             "quantiles 50 / 90 / 99%; action diff in half-range units"]
    if result["spread"] is not None:
        s = result["spread"]
        notes.append(f"seed spread (float32, seed {result['seeds'][1]} against "
                     f"{result['seeds'][0]}): action diff {s['action_diff']:.2e}, KS "
                     f"uncertainty {s['ks_uncertainty']:.3f}, KS risk {s['ks_risk']:.3f}, "
                     f"BC loss diff {s['bc_loss_diff']:.5f}")
        for p, ok in result["within_spread"].items():
            notes.append(f"{p}: {'within' if ok else 'NOT within'} the seed spread")
    print_table(f"learner quality by precision, {result['task']}, {result['device']}",
                ("precision", "seed", "BC loss", "uncertainty", "risk", "vs float32: action",
                 "KS u", "KS r", "s"), rows, notes=notes, min_width=150)
    if result.get("jobs"):
        js = result["job_settings"]
        print_table(f"jobs by precision, {result['task']}: {js['policy']} on {js['network']}, "
                    f"N = {js['robots']}, H = {js['humans']}, T = {js['steps']}, "
                    f"{js['backend']} physics",
                    ("precision", "seed", "successes", "effort", "RoHE", "s"),
                    [(r["precision"], str(r["seed"]), f"{r['successes']:.0f}",
                      f"{r['effort']:.0f}", f"{r['rohe']:.3f}", f"{r['seconds']:.0f}")
                     for r in result["jobs"]],
                    notes=["float32's seeds are the yardstick: a precision's job differs "
                           "from float32's of the same seed by chaos as much as by rounding"],
                    min_width=110)
