"""How close behaviour cloning gets to the expert: the pretrained robot policy under several
demonstration designs and learner settings, each next to the expert on the same episodes.

rules.md#learner-pretraining fixes the pretraining (1000 gradient steps on 5000 expert
pairs); how the pairs are collected, and a few learner details, are ours. This study
measures whether any reasonable choice leaves the pretrained policy clearly below the expert
(the regime the paper's claims are about). Each design is (demo pairs, demo worlds,
task-config overrides of the demo envs, learner-config overrides); demo worlds x (pairs /
worlds) steps from fresh resets, episodes that end reset at once (as `tasks.demos`). Every
row is evaluated with
`workers.expert_eval.run_episodes` on the same seeded initial states as the expert.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tasks.atomic import write_text_atomic


@dataclass(frozen=True)
class Design:
    name: str
    why: str
    pairs: int = 5000
    worlds: int = 100
    demo_task_config: dict[str, Any] = field(default_factory=dict)
    learner: dict[str, Any] = field(default_factory=dict)


COMMON_DESIGNS = (
    Design("default", "what the fleet uses: 100 worlds x 50 steps (drops and catches)"),
    Design("whole episodes", "10 worlds x 500 steps: 10 whole episodes", worlds=10),
    Design("500 pairs", "a tenth of the data: 10 worlds x 50 steps", pairs=500, worlds=10),
    Design("no obs normalisation",
           "raw observations into the MLPs (the paper is silent; rules.md#learner-ensemble)",
           learner={"normalize_obs": False}),
    Design("pretrain batch 64", "1000 steps at batch 64 instead of 512 (13 epochs)",
           learner={"batch": 64}),
)
TASK_DESIGNS: dict[str, tuple[Design, ...]] = {
    "ball_balance": (
        Design("vertical drops", "demos without horizontal throws (deployment has them)",
               demo_task_config={"ball_speed_range": (0.0, 0.0)}),
        Design("vertical, whole episodes", "10 whole episodes of vertical drops", worlds=10,
               demo_task_config={"ball_speed_range": (0.0, 0.0)}),
        Design("falling only", "degenerate: 100 worlds x 10 steps, most balls still falling",
               pairs=1000),
    ),
}


def designs_for(task: str) -> tuple[Design, ...]:
    return COMMON_DESIGNS + TASK_DESIGNS.get(task, ())


def run_study(task: str, episodes: int = 200, seeds: tuple[int, ...] = (0, 1),
              expert_file: Path | None = None) -> dict[str, Any]:
    """{expert: numbers, rows: [{design, why, seeds: [numbers per learner seed], mean}]};
    numbers = {success_rate, mean_return, violation_rate}."""
    from tasks.demos import generate_expert_demonstrations
    from tasks.experts.policy import expert_path, load_expert
    from workers.expert_eval import pretrained_policy, run_episodes

    path = Path(expert_file) if expert_file is not None else expert_path(task)
    expert = load_expert(task, device="cpu", path=path)
    import hashlib

    result: dict[str, Any] = {
        "task": task, "episodes": episodes, "seeds": list(seeds),
        "weights_sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
        "expert": run_episodes(task, expert, episodes, 0), "rows": []}
    for design in designs_for(task):
        obs, act = generate_expert_demonstrations(
            task, design.pairs, seed=0, expert_file=path, worlds=design.worlds,
            task_config=design.demo_task_config or None)
        per_seed = [run_episodes(task, pretrained_policy(task, seed, "cpu", (obs, act),
                                                         **design.learner), episodes, 0)
                    for seed in seeds]
        mean = {k: float(np.mean([r[k] for r in per_seed])) for k in per_seed[0]
                if k != "return_quantiles"}  # rates and mean return average; quantiles do not
        result["rows"].append({"design": design.name, "why": design.why,
                               "per_seed": per_seed, "mean": mean})
    return result


def format_study(result: dict[str, Any]) -> str:
    """A Markdown table: one row per design (means over learner seeds), the expert first;
    tasks that count every goal reached (allegro_hand) get a goals-per-episode column."""
    seeds = len(result["seeds"])
    goals = "successes_per_episode" in result["expert"]

    def cells(m: dict[str, Any]) -> str:
        return (f"{m['success_rate']:.3f} | {m['mean_return']:.1f} | {m['violation_rate']:.3f} |"
                + (f" {m['successes_per_episode']:.2f} |" if goals else ""))

    lines = ["| policy | success rate | mean return | violation rate |"
             + (" goals per episode |" if goals else "") + " design |",
             "| --- | --- | --- | --- |" + (" --- |" if goals else "") + " --- |",
             f"| expert | {cells(result['expert'])} the supervisor itself |"]
    lines += [f"| BC: {row['design']} | {cells(row['mean'])} {row['why']} |"
              for row in result["rows"]]
    lines.append("")
    lines.append(f"{result['episodes']} episodes per row from the same initial states; BC "
                 f"rows average {seeds} learner seeds.")
    return "\n".join(lines)


def write_study(result: dict[str, Any], path: Path) -> Path:
    import json

    write_text_atomic(path.with_suffix(".json"), json.dumps(result, indent=2) + "\n")
    write_text_atomic(path.with_suffix(".md"), f"# Behaviour cloning vs the expert: "
                      f"{result['task']}\n\n{format_study(result)}\n")
    return path.with_suffix(".md")
