"""Expert quality: the expert, a random policy and the behaviour-cloned robot policy.

Each policy runs `episodes` worlds for one episode each, from the same seeded initial
states. An episode ends at its first violation or at its end (timeout / success); its
return is the reward summed until then. Reported per policy: success_rate (episodes with a
success event), mean_return, violation_rate; for a task whose every reached goal is a
success (allegro_hand: the episode goes on with a new goal) also successes_per_episode,
the mean number of goals reached before the episode's end or first violation. The pretrained row is the learner
(`workers.learner.Learner`, rules.md#learner defaults) after `pretrain` on `pretrain_pairs`
expert pairs of `tasks.demos` (demo seed 0: states apart from the evaluation's): the paper
grid's setting for the task (`fleetpipe expert eval` reads it from configs/paper.yaml;
rules.md#learner-pretraining). Where that is not the paper's 5000, the report adds the row
`pretrained_5000` (the paper's pretraining) beside it.
"""

from __future__ import annotations

import hashlib
import json
import shlex
import subprocess
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from tasks.atomic import write_text_atomic

POLICIES = ("expert", "random", "pretrained")
# Reference rows: all-zero actions, and the paper's 5000-pair pretraining where the
# evaluated pretraining differs from it.
BASELINES = ("pretrained_5000", "zero")
# Percentiles of the episode returns in the report: where a success threshold on the
# return falls in each policy's distribution.
RETURN_QUANTILES = (0, 5, 25, 50, 75, 95, 100)


def run_episodes(task: str, policy: Callable[[np.ndarray], np.ndarray], episodes: int,
                 seed: int, keep_returns: bool = False) -> dict[str, Any]:
    """One episode in each of `episodes` worlds; success_rate, mean_return, violation_rate
    (and with keep_returns, `returns` and `violated`: each episode's, in world order)."""
    from tasks.base import make_task

    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    env = make_task(task, episodes, seed=seed)
    obs = env.reset(None)
    running = np.ones(env.n, dtype=bool)
    returns = np.zeros(env.n)
    violated = np.zeros(env.n, dtype=bool)
    successes = np.zeros(env.n, dtype=np.int64)
    for _ in range(env.episode_length):
        step = env.step(policy(obs))
        returns[running] = env.episode_return[running]
        violated |= running & step.violation
        successes += running & step.success
        running &= ~(step.done | step.violation)
        obs = step.obs
        if not running.any():
            break
    result: dict[str, Any] = {"success_rate": float((successes > 0).mean()),
                              "mean_return": float(returns.mean()),
                              "violation_rate": float(violated.mean()),
                              "return_quantiles": {f"{q:g}": float(np.quantile(returns, q / 100))
                                                   for q in RETURN_QUANTILES}}
    if not env.task.success_ends_episode:
        result["successes_per_episode"] = float(successes.mean())
    if keep_returns:
        result["returns"] = [round(float(r), 2) for r in returns]
        result["violated"] = [bool(v) for v in violated]
    return result


def return_quantiles(returns: list[float]) -> dict[str, float]:
    """min, 5%, 10%, 25%, 50% and max of episode returns."""
    q = np.quantile(np.asarray(returns), [0.0, 0.05, 0.1, 0.25, 0.5, 1.0])
    return {k: round(float(v), 1) for k, v in zip(("min", "q05", "q10", "q25", "median",
                                                    "max"), q, strict=True)}


def random_policy(task: str, seed: int) -> Callable[[np.ndarray], np.ndarray]:
    """Uniform actions in the task's action box."""
    from tasks.base import task_class

    t = task_class(task)()
    low, high = t.action_low, t.action_high
    rng = np.random.default_rng(seed)
    return lambda obs: rng.uniform(low, high, size=(obs.shape[0], low.shape[0]))


def pretrained_policy(task: str, seed: int, device: str,
                      demos: tuple[np.ndarray, np.ndarray] | None = None,
                      **learner_overrides: Any) -> Callable[[np.ndarray], np.ndarray]:
    """The learner's ensemble mean after BC pretraining on `demos` (obs, act), by default
    the job's pretraining pairs (`pretrain_pairs` of the config); `learner_overrides` go to
    `LearnerConfig.for_task`."""
    from tasks.base import task_class
    from tasks.demos import pretraining_pairs
    from workers.learner import Learner, LearnerConfig

    t = task_class(task)()
    cfg = LearnerConfig.for_task(task, **learner_overrides)
    learner = Learner(t.obs_dim, t.act_dim, t.action_low, t.action_high, cfg,
                      device=device, seed=seed)
    learner.pretrain(*(demos if demos is not None else pretraining_pairs(task, cfg.pretrain_pairs)))
    return lambda obs: learner.act(obs)[0]


def evaluate_all(task: str, episodes: int = 100, seed: int = 0,
                 device: str = "auto", pretrain_pairs: int | None = None) -> dict[str, Any]:
    """{expert, random, pretrained: {success_rate, mean_return, violation_rate}} plus
    `success_return` and `pretrain_pairs`; the pretrained row pretrains on `pretrain_pairs`
    expert pairs (None: the learner's default, the paper's 5000), and where that is not
    5000 the row `pretrained_5000` is the paper's pretraining on the same episodes."""
    import torch

    from tasks.base import task_class
    from tasks.demos import DEMO_PAIRS
    from tasks.experts.policy import load_expert

    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    expert = load_expert(task, device=device)
    expert_run = run_episodes(task, expert, episodes, seed, keep_returns=True)
    # The expert's return distribution (non-violating episodes): what the success threshold
    # is chosen from.
    kept = [r for r, v in zip(expert_run.pop("returns"), expert_run.pop("violated"),
                              strict=True) if not v]
    results: dict[str, Any] = {
        "expert": expert_run,
        "expert_returns": return_quantiles(kept) if kept else None,
        "random": run_episodes(task, random_policy(task, seed), episodes, seed),
    }
    pairs = DEMO_PAIRS if pretrain_pairs is None else int(pretrain_pairs)
    results["pretrain_pairs"] = pairs
    results["pretrained"] = run_episodes(
        task, pretrained_policy(task, seed, device, pretrain_pairs=pairs), episodes, seed)
    if pairs != DEMO_PAIRS:
        results["pretrained_5000"] = run_episodes(
            task, pretrained_policy(task, seed, device, pretrain_pairs=DEMO_PAIRS), episodes,
            seed)
    results["zero"] = run_episodes(task, lambda obs: np.zeros((obs.shape[0], expert.act_dim)),
                                   episodes, seed)
    results["success_return"] = task_class(task).default_config().get("success_return")
    results["success_rule"] = task_class(task)().success_rule()
    return results


def _rows(results: dict[str, Any]) -> list[tuple[str, dict[str, float]]]:
    """(policy, its numbers) in report order: the three required rows, then baselines."""
    return [(name, results[name]) for name in (*POLICIES, *(b for b in BASELINES
                                                             if b in results))]


def success_rule(task: str, results: dict[str, Any]) -> str:
    """What counts as a success in `task`, in words (`Task.success_rule`, as `results`
    recorded it, else from the task)."""
    from tasks.base import task_class

    return results.get("success_rule") or task_class(task)().success_rule()


def _pairs(results: dict[str, Any]) -> int:
    """The pretraining pairs of the pretrained row (5000 in reports from before the field)."""
    from tasks.demos import DEMO_PAIRS

    return int(results.get("pretrain_pairs", DEMO_PAIRS))


def _per_goal(results: dict[str, Any]) -> bool:
    return "successes_per_episode" in results["expert"]


def format_table(task: str, results: dict[str, Any]) -> str:
    goals = _per_goal(results)
    lines = [f"{task}: success = {success_rule(task, results)}; pretrained on "
             f"{_pairs(results)} expert pairs",
             f"{'policy':<16}{'success_rate':>14}{'mean_return':>14}{'violation_rate':>16}"
             + (f"{'goals/episode':>15}" if goals else "")]
    lines += [f"{name:<16}{row['success_rate']:>14.2f}{row['mean_return']:>14.1f}"
              f"{row['violation_rate']:>16.2f}"
              + (f"{row['successes_per_episode']:>15.2f}" if goals else "")
              for name, row in _rows(results)]
    return "\n".join(lines)


def _git_commit() -> str:
    """HEAD of this checkout, or $FLEETPIPE_COMMIT where the code runs from an exported
    tree without git (a GPU machine's copy)."""
    import os

    if os.environ.get("FLEETPIPE_COMMIT"):
        return os.environ["FLEETPIPE_COMMIT"]
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def train_command(task: str, cfg: dict[str, Any]) -> str:
    """The `fleetpipe expert train` command that trains `cfg` (a saved PPOConfig as a dict):
    --steps and --envs, then --set for every learning field off the task's defaults
    (`ppo_config(task)`), so the line reproduces the run; how it ran (threads, device,
    time limits) is in the paragraph around it."""
    from dataclasses import asdict

    from tasks.experts.ppo import RUN_FIELDS, ppo_config

    defaults = asdict(ppo_config(task))
    parts = [f"fleetpipe expert train {task} --steps {cfg.get('total_steps')} --envs "
             f"{cfg.get('n_envs')}"]
    if cfg.get("physics", "cpu") != "cpu":
        parts.append(f"--physics {cfg['physics']}")
    for key in sorted(cfg):
        if key in RUN_FIELDS or key in ("total_steps", "n_envs", "seed") or key not in defaults:
            continue
        if cfg[key] != defaults[key]:
            value = (json.dumps(cfg[key], separators=(",", ":")) if isinstance(cfg[key], list)
                     else cfg[key])
            parts.append(f"--set {shlex.quote(f'{key}={value}')}")  # [ ] unquoted: a glob
    return " ".join(parts)


def _training_line(task: str, train: dict[str, Any], cfg: dict[str, Any],
                   last: dict[str, Any]) -> str:
    """The report's training paragraph: command, compute, time and the last log line."""
    command = train_command(task, cfg)
    hardware = train.get("hardware")
    if isinstance(hardware, str):  # weight files of older training runs: the machine in words
        where = hardware
    elif hardware:
        command += f" --threads {hardware['physics_threads']} --device {cfg.get('device')}"
        where = (f"{hardware['cpus']} CPU cores ({hardware['physics_threads']} MuJoCo "
                 f"threads), nets on {hardware['nets']}")
    else:
        where = "the shared 2-core machine"
    if cfg.get("time_limit_s"):
        command += f" --time-limit {cfg['time_limit_s']:g}"
    timing = train.get("timing")
    split = (f" (physics {timing['physics_s']:.0f} s, policy {timing['policy_s']:.0f} s, "
             f"PPO updates {timing['update_s']:.0f} s)" if timing else "")
    return (f"PPO (`{command}`), seed {cfg.get('seed')}: {train.get('steps')} robot-steps "
            f"in {train.get('wall_s', 0):.0f} s{split} on {where}. Last log line "
            f"(stochastic policy, last 500 episodes): mean return "
            f"{last.get('mean_return', float('nan')):.1f}, violation rate "
            f"{last.get('violation_rate', float('nan')):.3f}. Log: `{task}.train.jsonl`.")


def write_report(task: str, results: dict[str, Any], episodes: int, seed: int,
                 pairs_source: str | None = None) -> Path:
    """artifacts/experts/<task>.json and <task>.md: the three rows, the command, the
    expert's training summary and weight hash. `pairs_source`: where the pretrained row's
    pair count comes from, in words (None: given on the command line)."""
    from tasks.demos import DEMO_PAIRS
    from tasks.experts.policy import expert_path, read_expert_file

    weights = expert_path(task)
    train = read_expert_file(weights).get("train", {})
    pairs = _pairs(results)
    command = (f"fleetpipe expert eval {task} --episodes {episodes} --seed {seed}"
               + ("" if pairs_source else f" --pretrain-pairs {pairs}") + " --report")
    where = f" ({pairs_source})" if pairs_source else ""
    paper_row = ("" if pairs == DEMO_PAIRS else
                 "; pretrained_5000: the same learner after the paper's 5000 pairs "
                 "(Section 5), a reference")
    payload = {
        "task": task, "command": command, "episodes": episodes, "seed": seed,
        "pretrain_pairs": pairs, "pretrain_pairs_source": pairs_source or "--pretrain-pairs",
        "weights": weights.name,
        "weights_sha256": hashlib.sha256(weights.read_bytes()).hexdigest(),
        "code_commit": _git_commit(), "results": results, "train": train,
    }
    write_text_atomic(weights.with_suffix(".json"), json.dumps(payload, indent=2) + "\n")
    cfg = train.get("config", {})
    last = (train.get("last") or [{}])[-1]
    md = [
        f"# Expert: {task}",
        "",
        f"Weights: `{weights.name}` (sha256 `{payload['weights_sha256'][:16]}...`), an MLP "
        f"{cfg.get('hidden')} (tanh) behind a fixed observation normaliser; loaded with "
        "`tasks.experts.load_expert` (`torch.load(weights_only=True)`).",
        "",
        "## Training",
        "",
        _training_line(task, train, cfg, last),
        "",
        "## Evaluation",
        "",
        f"`{command}` (code {payload['code_commit']}); {episodes} episodes per policy from "
        f"the same initial states; success = {success_rule(task, results)}. pretrained: "
        f"`workers.learner.Learner` (rules.md#learner defaults) after `pretrain` on {pairs} "
        f"expert pairs of `tasks.demos`{where}{paper_row}; zero: all actions 0 (a "
        f"reference, not one of the three required rows).",
        *([] if not results.get("expert_returns") else [
            "", "Expert returns of its non-violating episodes: "
            + ", ".join(f"{k} {v:.0f}" for k, v in results["expert_returns"].items())
            + "."]),
        "",
        "| policy | success rate | mean return | violation rate |"
        + (" goals per episode |" if _per_goal(results) else ""),
        "| --- | --- | --- | --- |" + (" --- |" if _per_goal(results) else ""),
    ]
    md += [f"| {name} | {row['success_rate']:.2f} | {row['mean_return']:.1f} | "
           f"{row['violation_rate']:.2f} |"
           + (f" {row['successes_per_episode']:.2f} |" if _per_goal(results) else "")
           for name, row in _rows(results)]
    rows_q = [(name, row["return_quantiles"]) for name, row in _rows(results)
              if "return_quantiles" in row]
    if rows_q:
        md += ["", "Episode returns (a violating episode counts up to its violation), "
               "percentiles over the episodes:", "",
               "| policy | " + " | ".join(f"{q}%" for q in RETURN_QUANTILES) + " |",
               "| --- |" + " --- |" * len(RETURN_QUANTILES)]
        md += [f"| {name} | " + " | ".join(f"{q[f'{p:g}']:.1f}" for p in RETURN_QUANTILES)
               + " |" for name, q in rows_q]
    expert_row, pre_row = results["expert"], results["pretrained"]
    if expert_row["mean_return"] > 0:
        share = pre_row["mean_return"] / expert_row["mean_return"]
        goals = (f", goals per episode {pre_row['successes_per_episode']:.2f} vs "
                 f"{expert_row['successes_per_episode']:.2f}" if _per_goal(results) else "")
        md += ["", f"The pretrained robot policy reaches {share:.0%} of the expert's mean "
               f"return (success {pre_row['success_rate']:.2f} vs "
               f"{expert_row['success_rate']:.2f}{goals})."]
    study = weights.with_suffix(".bc_study.json")
    rows = json.loads(study.read_text()) if study.exists() else None
    if rows is not None and rows.get("weights_sha256") != payload["weights_sha256"]:
        rows = None  # a study of other weights: not cited
    if rows is not None:  # `fleetpipe expert study TASK --report` on these weights
        rates = [r["mean"]["success_rate"] for r in rows["rows"]]
        md += ["", f"How close behaviour cloning gets under other demonstration designs and "
               f"learner settings: `{study.with_suffix('.md').name}` (`fleetpipe expert "
               f"study {task} --report`): over {len(rates)} designs the pretrained success "
               f"rate spans {min(rates):.2f} to {max(rates):.2f}, the expert's is "
               f"{rows['expert']['success_rate']:.2f}."]
    md.append("")
    write_text_atomic(weights.with_suffix(".md"), "\n".join(md))
    return weights.with_suffix(".md")
