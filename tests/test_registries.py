"""The registries agree with each other, with the policy files and with the job ids of
existing sweep folders."""

from __future__ import annotations

from pathlib import Path

import pytest

from pipeline.config import expand, load_config
from pipeline.read.labels import LABELS, PAPER_ORDER
from tasks.base import _REGISTRY, TASKS, task_class, task_info
from workers.allocation import POLICIES, REGISTRY, load_task_hyperparams, policy_info
from workers.networks import NETWORK_NAMES, OPTIONS

POLICY_DIR = Path(__file__).resolve().parents[1] / "configs" / "policies"


def test_every_policy_file_is_a_registered_task_with_one_section_per_runnable_policy():
    """A section of an unregistered policy would silently enter every job id of its task (as
    a shared key); a runnable policy without a section fails its jobs."""
    files = sorted(p.stem for p in POLICY_DIR.glob("*.yaml"))
    assert set(files) == set(TASKS), f"tasks vs policy files: {set(files) ^ set(TASKS)}"
    for task in files:
        table = load_task_hyperparams(task)
        runnable = {p for p in POLICIES
                    if task_info(task).goal_conditioned or not policy_info(p).needs_goal_risk}
        assert set(table) == runnable, (
            f"configs/policies/{task}.yaml sections {sorted(table)} != the registered "
            f"policies that run on {task}: {sorted(runnable)}")


@pytest.mark.parametrize("task", [t for t, info in _REGISTRY.items() if info.module])
def test_built_tasks_declare_what_the_registry_says(task):
    info, cls = task_info(task), task_class(task)
    assert (cls.name, cls.obs_dim, cls.act_dim, cls.episode_length, cls.goal_conditioned) == (
        info.name, info.obs_dim, info.act_dim, info.episode_length, info.goal_conditioned)
    assert info.module.startswith("tasks.")  # the task floor: tasks never import upwards


def test_registry_keys_are_the_entries_names():
    from workers.networks import REGISTRY as NETWORKS

    assert all(k == v.name for k, v in _REGISTRY.items())
    assert all(k == v.name for k, v in REGISTRY.items())
    assert all(k == v.name for k, v in NETWORKS.items())
    assert NETWORK_NAMES == tuple(OPTIONS) == tuple(NETWORKS)


def test_make_network_dispatches_through_the_network_registry(monkeypatch):
    """A network is its registry entry: an added entry is built by its own builder with its
    option defaults, and a name without one is an error (never another network)."""
    import numpy as np

    from workers import networks

    def build(n, rng, steps, opts, data_dir):
        return networks.Network("half", np.full(n, opts["p"]), steps, opts)

    entry = networks.NetworkInfo("half", {"p": 0.5}, build)
    monkeypatch.setitem(networks.REGISTRY, "half", entry)
    net = networks.make_network("half", 4, seed=0, total_steps=10)
    assert net.name == "half" and net.initial_p.tolist() == [0.5] * 4
    assert networks.make_network("half", 2, seed=0, total_steps=10, p=0.25).initial_p.tolist() \
        == [0.25, 0.25]
    monkeypatch.delitem(networks.REGISTRY, "gilbert_elliott")
    with pytest.raises(ValueError, match="unknown network 'gilbert_elliott'"):
        networks.make_network("gilbert_elliott", 4, seed=0, total_steps=10)


def test_capabilities():
    assert [p for p in POLICIES if policy_info(p).needs_goal_risk] == ["ft"]
    assert [p for p in POLICIES if policy_info(p).proposed] == ["n_asa", "asa"]
    assert sorted(t for t in TASKS if task_info(t).goal_conditioned) == [
        "allegro_hand", "ball_balance"]


def test_labels_and_paper_orders_name_only_registered_things():
    known = {"policy": set(POLICIES), "task": set(TASKS), "network": set(NETWORK_NAMES)}
    for axis, names in PAPER_ORDER.items():
        assert set(names) <= known[axis], axis
    for axis, labels in LABELS.items():
        assert set(labels) <= known[axis], axis
    assert set(PAPER_ORDER["policy"]) == set(POLICIES)


# Job ids of configs/paper.yaml at commit af739ce: existing sweep folders resume only while
# these stay the same. The anymal and allegro_hand ids moved on 2026-12-21 with the grid's
# 1000 pretraining pairs on those tasks (configs/paper_5000_pairs.yaml gives the old ones).
PAPER_IDS = {
    ("ball_balance", "always", "random", 0): "ball_balance-always-random-s0-c1e86d95",
    ("ball_balance", "always", "random", 1): "ball_balance-always-random-s1-5b59ae2c",
    ("ball_balance", "always", "fe", 1): "ball_balance-always-fe-s1-a57c8346",
    ("ball_balance", "changing_scarce", "fe", 2): "ball_balance-changing_scarce-fe-s2-521fcf84",
    ("ball_balance", "5g", "n_asa", 1): "ball_balance-5g-n_asa-s1-9fa1713a",
    ("anymal", "always", "fd", 2): "anymal-always-fd-s2-562be5c1",
    ("allegro_hand", "5g", "asa", 2): "allegro_hand-5g-asa-s2-ad2afeb4",
}


def test_paper_job_ids_are_pinned():
    jobs = expand(load_config("paper"))
    assert len(jobs) == 390
    got = {(j.task, j.network, j.policy, j.seed): j.job_id for j in jobs}
    assert {k: got[k] for k in PAPER_IDS} == PAPER_IDS
