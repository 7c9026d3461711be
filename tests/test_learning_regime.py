"""The paper grid's learning regime (rules.md#learner-pretraining): on humanoid, anymal and
allegro_hand the robot policy after the grid's BC pretraining is at most half as good as
its supervisor, and the committed expert reports were made under that setting."""

from __future__ import annotations

import json

import pytest

from pipeline.commands.expert import grid_pretrain_pairs
from tasks.experts import expert_path

LEARNING_TASKS = ("humanoid", "anymal", "allegro_hand")


def _measure(task: str, row: dict) -> float:
    """Success as the task counts it: goals per episode where every goal is one (allegro_hand),
    else the share of successful episodes."""
    return row.get("successes_per_episode", row["success_rate"])


@pytest.mark.parametrize("task", LEARNING_TASKS)
def test_committed_report_is_the_grid_regime(task):
    path = expert_path(task).with_suffix(".json")
    if not path.exists():
        pytest.skip(f"no committed report for {task}")
    report = json.loads(path.read_text())
    rows = report["results"]
    # made with the pairs configs/paper.yaml gives the task's jobs (5000 before the field)
    assert report.get("pretrain_pairs", 5000) == grid_pretrain_pairs(task)
    assert rows.get("pretrain_pairs", 5000) == grid_pretrain_pairs(task)
    expert, pretrained = _measure(task, rows["expert"]), _measure(task, rows["pretrained"])
    assert pretrained <= 0.5 * expert, (task, pretrained, expert)
    if grid_pretrain_pairs(task) != 5000:  # the paper's pairs beside it, better alone
        assert _measure(task, rows["pretrained_5000"]) > pretrained


@pytest.mark.slow
def test_anymal_pretrained_policy_is_well_below_the_expert():
    # About a minute on one thread (85 s on the shared 2-core machine): 1000 BC steps of 5
    # members, then 50 episodes of 2500 steps.
    from workers.expert_eval import pretrained_policy, run_episodes

    if not expert_path("anymal").exists():
        pytest.skip("no shipped anymal expert")
    pairs = grid_pretrain_pairs("anymal")
    row = run_episodes("anymal", pretrained_policy("anymal", 0, "cpu", pretrain_pairs=pairs),
                       50, seed=0)
    # Measured at 1000 pairs, 50 episodes, seeds 0/1/2: 0.28 / 0.26 / 0.28 (the expert 0.98,
    # seed 0). Binomial(50, 0.27) has sd 0.063: the upper bound 0.49 (half the expert) is
    # 3.5 sd above, the lower 0.06 (the robots still walk some episodes: there is
    # something to build on) 3.3 sd below.
    assert 0.06 <= row["success_rate"] <= 0.49, row


@pytest.mark.slow
def test_quick_sweep_robots_learn_from_their_humans(tmp_path):
    """configs/quick.yaml is in the paper's regime: with its learner, its 20 robots alone
    reach few goals in its 1,000 steps, and with its 2 humans always at work many more,
    because the robots learn from what the humans show them. About 30 s on one thread."""
    from pipeline.config import expand, load_config
    from workers.fleet import run_job

    job = next(j for j in expand(load_config("quick"))
               if j.policy == "random" and j.network == "always" and j.seed == 0)
    alone = run_job(dict(job.spec(tmp_path / "alone"), n_humans=0))
    spec = job.spec(tmp_path / "helped")
    budget = spec["n_humans"] * spec["steps"]  # every human busy at every step
    spec["overrides"] = {**spec["overrides"], "policy_params": {
        **spec["overrides"].get("policy_params", {}), "budget": budget}}
    helped = run_job(spec)
    # Measured on the AMD EPYC (commit 87d1201): 2 goals alone, 175 helped.
    successes = (alone["final"]["cumulative_success"], helped["final"]["cumulative_success"])
    assert successes[0] <= 15 and successes[1] >= 100, successes
