"""Sweep config schema: malformed configs are rejected naming the field, grid expansion
counts, override composition, stable ids."""

from __future__ import annotations

import copy
import hashlib
import json
import re
from pathlib import Path

import pytest
import yaml

from pipeline import config as cfg
from pipeline.config import ConfigError, canonical_json, expand, load_config, parse_config
from tasks.paths import CONFIGS

BASE = {
    "name": "t",
    "defaults": {"n_robots": 8, "n_humans": 2, "steps": 40},
    "grid": {"tasks": ["ball_balance"], "networks": ["always", "mixed_scarce"],
             "policies": ["random", "asa"], "seeds": [0, 1]},
}


def with_(path: str, value, base: dict | None = None) -> dict:
    """BASE with the value at dotted `path` replaced (`a.b.0` indexes lists)."""
    raw = copy.deepcopy(base or BASE)
    *parents, last = path.split(".")
    node = raw
    for key in parents:
        node = node[int(key)] if isinstance(node, list) else node.setdefault(key, {})
    if isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value
    return raw


# (config, substrings the message must contain: the field, the bad value, the valid ones)
MALFORMED = {
    "unknown task": (with_("grid.tasks", ["ball_balance", "humanoidd"]),
                     ["grid.tasks[1]", "'humanoidd'", "'allegro_hand'"]),
    "unknown network": (with_("grid.networks", ["always", "wifi"]),
                        ["grid.networks[1]", "'wifi'", "'mixed_scarce'", "'5g'"]),
    "unknown policy": (with_("grid.policies", ["asaa"]), ["grid.policies[0]", "'asaa'", "'n_asa'"]),
    "n_humans > n_robots": (with_("defaults.n_humans", 9),
                            ["defaults.n_humans", "n_humans 9 > n_robots 8"]),
    "n_humans > n_robots by override": (
        with_("overrides", [{"match": {"policy": "asa"}, "set": {"n_robots": 1}}]),
        ["overrides[0].set.n_robots", "n_humans 2 > n_robots 1", "asa"]),
    "zero steps": (with_("defaults.steps", 0), ["defaults.steps", "greater than 0", "(got 0)"]),
    "negative steps": (with_("defaults.steps", -5), ["defaults.steps", "(got -5)"]),
    "steps as string": (with_("defaults.steps", "1000"),
                        ["defaults.steps", "valid integer", "(got '1000')"]),
    "n_robots as float": (with_("defaults.n_robots", 8.0), ["defaults.n_robots", "(got 8.0)"]),
    "seed as bool": (with_("grid.seeds", [0, True]), ["grid.seeds[1]", "(got True)"]),
    "repeated seed": (with_("grid.seeds", [0, 1, 1]), ["grid.seeds", "repeated", "[1]"]),
    "empty grid axis": (with_("grid.policies", []), ["grid.policies", "at least 1"]),
    "missing grid axis": ({**BASE, "grid": {k: v for k, v in BASE["grid"].items() if k != "seeds"}},
                          ["grid.seeds", "Field required"]),
    "unknown top-level key": (with_("overide", []), ["'overide'", "valid keys", "overrides"]),
    "unknown key in defaults": (with_("defaults.n_robot", 3),
                                ["defaults", "'n_robot'", "n_robots"]),
    "unknown key in override set": (with_("overrides", [{"set": {"t_r": 3}}]),
                                    ["overrides[0].set", "'t_r'", "t_R"]),
    "unknown key in match": (with_("overrides", [{"match": {"tasks": "ball_balance"},
                                                  "set": {"steps": 5}}]),
                             ["overrides[0].match", "'tasks'", "task"]),
    "bad value in match": (with_("overrides", [{"match": {"policy": "fdd"}, "set": {"steps": 5}}]),
                           ["overrides[0].match.policy[0]", "'fdd'", "'fd'"]),
    "ft on humanoid": (with_("grid.tasks", ["humanoid"], with_("grid.policies", ["ft", "asa"])),
                       ["grid.policies", "'ft'", "humanoid", "allegro_hand, ball_balance",
                        "skip_ft_without_goals"]),
    "unknown stage": (with_("stages", {"n_humans": [1, 2]}),
                      ["stages.n_humans", "'n_human'", "'t_T'", "'t_R'", "'pretrain_pairs'"]),
    "too few pretraining pairs": (with_("stages", {"pretrain_pairs": [10, 500]}),
                                  ["stages.pretrain_pairs", "pretrain_pairs",
                                   "greater than or equal to 50", "(got 10)"]),
    "pretraining pairs as float": (with_("defaults.learner", {"pretrain_pairs": 500.5}),
                                   ["defaults.learner", "pretrain_pairs", "(got 500.5)"]),
    "zero ablation value": (with_("stages", {"t_T": [0, 5]}), ["stages.t_T[0]", "(got 0)"]),
    "negative ablation value": (with_("stages", {"t_R": [5, -1]}), ["stages.t_R[1]", "(got -1)"]),
    "repeated ablation value": (with_("stages", {"t_T": [1, 5, 5]}), ["stages", "'t_T'", "repeated"]),
    "empty ablation stage": (with_("stages", {"t_R": []}), ["stages.t_R", "at least 1"]),
    "ablation n_human > n_robots": (with_("stages", {"n_human": [1, 50]}),
                                    ["stages.n_human", "n_humans 50 > n_robots 8"]),
    "ablation value as string": (with_("stages", {"t_T": ["5"]}), ["stages.t_T[0]", "(got '5')"]),
    "bad backend": (with_("defaults.backend", "tpu"), ["defaults.backend", "'cpu'", "'gpu'", "'tpu'"]),
    "bad device": (with_("defaults.device", "gpu0"), ["defaults.device", "'gpu0'", "cuda:<index>"]),
    "unknown network option": (
        with_("overrides", [{"match": {"network": "mixed_scarce"},
                             "set": {"network_options": {"p_hi": 0.8}}}]),
        ["overrides[0].set.network_options", "'p_hi'", "mixed_scarce", "p_high"]),
    "network option of another network": (
        with_("defaults.network_options", {"ramp_start": 0.1}),
        ["defaults.network_options", "'ramp_start'", "'always'", "changing_scarce take(s) it"]),
    "unknown policy hyperparameter": (
        with_("overrides", [{"match": {"policy": "asa"}, "set": {"policy_params": {"tresh": 1}}}]),
        ["overrides[0].set.policy_params", "'tresh'", "'asa'", "threshold"]),
    "fault with unknown key": (with_("defaults.fault", {"crash": True}),
                               ["defaults.fault", "'crash'", "crash_process"]),
    "root is a list": ([1, 2], ["must be a mapping", "list"]),
}


@pytest.mark.parametrize("name", list(MALFORMED))
def test_malformed_config_is_rejected_naming_the_field(name: str) -> None:
    raw, expected = MALFORMED[name]
    with pytest.raises(ConfigError) as info:
        parse_config(raw, source="bad.yaml")
    message = str(info.value)
    for text in expected:
        assert text in message, f"{name}: {text!r} not in:\n{message}"


def test_learner_override_checked_against_learner_config() -> None:
    raw = with_("overrides", [{"match": {"task": "ball_balance"},
                               "set": {"learner": {"batch": 64, "lr_actor": 1e-3}}}])
    with pytest.raises(ConfigError) as info:
        parse_config(raw)
    message = str(info.value)
    assert "overrides[0].set.learner.lr_actor: unknown key" in message
    assert "valid learner keys" in message and "lr" in message
    raw = with_("defaults.learner", {"lr": "fast"})
    with pytest.raises(ConfigError, match=r"defaults\.learner\.lr: .*'fast'"):
        parse_config(raw)
    assert parse_config(with_("defaults.learner", {"batch": 64})).config.defaults.learner == {
        "batch": 64}


def test_yaml_errors_name_the_file(tmp_path: Path) -> None:
    path = tmp_path / "dup.yaml"
    path.write_text("grid:\n  tasks: [ball_balance]\n  tasks: [humanoid]\n")
    with pytest.raises(ConfigError, match=r"dup\.yaml: not valid YAML.*'tasks' appears twice"):
        load_config(path)
    with pytest.raises(ConfigError, match=r"not found \(configs/ has: .*paper"):
        load_config(tmp_path / "missing.yaml")


def test_rejected_before_any_job_runs(tmp_path: Path) -> None:
    """A bad config stops run_sweep before it makes the sweep folder or starts Ray."""
    import ray

    from pipeline.run.sweep import run_sweep

    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(with_("defaults.n_humans", 99)))
    out = tmp_path / "out"
    ray_before = ray.is_initialized()
    with pytest.raises(ConfigError, match="defaults.n_humans"):
        run_sweep(path, out=out, tracking=False, aggregate=False)
    assert not out.exists()
    assert ray.is_initialized() == ray_before  # no Ray started for it


# ----------------------------------------------------------------------------- expansion


def test_paper_expands_to_390_jobs() -> None:
    jobs = expand(load_config("paper"))
    assert len(jobs) == 390
    assert len({j.job_id for j in jobs}) == 390
    ft = [j for j in jobs if j.policy == "ft"]
    assert len(ft) == 2 * 5 * 3 and {j.task for j in ft} == {"allegro_hand", "ball_balance"}
    for task in ("humanoid", "anymal"):
        assert sum(j.task == task for j in jobs) == 5 * 6 * 3
    for task in ("allegro_hand", "ball_balance"):
        assert sum(j.task == task for j in jobs) == 5 * 7 * 3
    s = jobs[0].settings
    assert (s["n_robots"], s["n_humans"], s["steps"], s["t_T"], s["t_R"], s["t_B"]) == (
        100, 5, 10_000, 5, 5, 5)
    # no stray overrides: only the learning regime's pretraining pairs (rules.md#departures)
    assert all(j.settings == s or j.settings["policy_params"]
               or (j.task in ("anymal", "allegro_hand")
                   and j.settings == {**s, "learner": {"pretrain_pairs": 1000}})
               for j in jobs)


def _pretrain_pairs(name: str) -> dict[str, set[int]]:
    """Per task, the pretraining pair counts of the sweep config `name`'s jobs."""
    from workers.learner_config import LearnerConfig

    out: dict[str, set[int]] = {}
    for job in expand(load_config(name)):
        pairs = LearnerConfig.for_task(job.task, **job.settings["learner"]).pretrain_pairs
        out.setdefault(job.task, set()).add(pairs)
    return out


def test_paper_grid_pretraining_is_what_the_rules_state():
    from pipeline.commands.expert import grid_pretrain_pairs

    # docs/rules.md#learner-pretraining states the grid's pairs per task in one line.
    text = (CONFIGS.parent / "docs" / "rules.md").read_text()
    line = re.search(r"`configs/paper\.yaml` pretrains on:\s+([^.]*)\.", text)
    assert line, "rules.md#learner-pretraining lost its per-task line"
    stated = {task: {int(n.replace(",", ""))} for task, n in
              re.findall(r"(\w+) ([\d,]+)", line.group(1))}
    assert stated == _pretrain_pairs("paper") == {
        "ball_balance": {5000}, "humanoid": {5000}, "anymal": {1000}, "allegro_hand": {1000}}
    assert {t: {grid_pretrain_pairs(t)} for t in stated} == stated  # what expert eval reports
    # The configs extending paper keep its regime.
    assert _pretrain_pairs("paper_calibrated") == _pretrain_pairs("paper_gpu") == stated


def test_paper_5000_pairs_is_the_papers_pretraining_with_the_old_ids():
    assert _pretrain_pairs("paper_5000_pairs") == {t: {5000} for t in cfg.TASKS}
    paper = {(j.task, j.network, j.policy, j.seed): j.job_id for j in expand(load_config("paper"))}
    full = {(j.task, j.network, j.policy, j.seed): j.job_id
            for j in expand(load_config("paper_5000_pairs"))}
    assert paper.keys() == full.keys() and len(full) == 390
    # ball_balance and humanoid jobs are the same jobs; the others differ in their pairs.
    for key, job_id in full.items():
        assert (job_id == paper[key]) == (key[0] in ("ball_balance", "humanoid")), key
    # 5000 pairs are left out of ids: the ids paper.yaml gave before its 1000-pair override.
    assert full[("anymal", "always", "fd", 2)] == "anymal-always-fd-s2-f30fd67a"
    assert full[("allegro_hand", "5g", "asa", 2)] == "allegro_hand-5g-asa-s2-ab9be25f"


def test_ablation_stages() -> None:
    loaded = load_config("ablations")
    expected = {"n_human": ("n_humans", [1, 5, 10, 25, 50]), "t_T": ("t_T", [1, 5, 25, 100, 500]),
                "t_R": ("t_R", [1, 5, 10, 25, 50])}
    for stage, (setting, values) in expected.items():
        jobs = expand(loaded, stage)
        assert len(jobs) == 5 * 4 * 3
        assert all(j.policy == "asa" and j.network == "always" for j in jobs)
        assert sorted({j.settings[setting] for j in jobs}) == values
        assert {j.task for j in jobs} == set(cfg.TASKS) and {j.seed for j in jobs} == {0, 1, 2}
        others = {k for k in ("n_humans", "t_T", "t_R") if k != setting}
        assert all(j.settings[k] == 5 for j in jobs for k in others)
        assert all(j.stages[stage] == j.settings[setting] for j in jobs)
    everything = expand(loaded)
    # The four stages share their default cell (5, 5, 5, 5000 pairs): 4 tasks x 3 seeds
    # run once.
    assert len(everything) == 3 * 60 + 36 - 3 * 12
    shared = [j for j in everything if len(j.stages) == 4]
    assert len(shared) == 12 and all(j.stages == {"n_human": 5, "t_T": 5, "t_R": 5,
                                                  "pretrain_pairs": 5000} for j in shared)
    with pytest.raises(ConfigError, match="no such stage"):
        expand(load_config("paper"), "t_T")


def test_pretrain_pairs_stage_keeps_the_default_cell_and_its_id() -> None:
    """The pair count is a learner setting; at its default (5000) it is left out of the
    settings, so the default cell keeps the id it had before the stage existed."""
    loaded = load_config("ablations")
    jobs = expand(loaded, "pretrain_pairs")
    assert len(jobs) == 3 * 4 * 3
    pairs = {j.job_id: j.settings["learner"].get("pretrain_pairs", 5000) for j in jobs}
    assert sorted(set(pairs.values())) == [500, 1000, 5000]
    default = [j for j in jobs if pairs[j.job_id] == 5000]
    assert all(j.settings["learner"] == {} for j in default)
    # The same jobs (same ids) as the other stages' default cell.
    n_human_default = {j.job_id for j in expand(loaded, "n_human") if j.settings["n_humans"] == 5}
    assert {j.job_id for j in default} == n_human_default
    assert len(expand(loaded)) == 3 * 60 + 36 - 3 * 12
    # Written out explicitly at the default, the setting changes no id either.
    explicit = with_("defaults.learner", {"pretrain_pairs": 5000})
    assert [j.job_id for j in expand(parse_config(explicit))] == \
        [j.job_id for j in expand(parse_config(BASE))]
    fewer = with_("defaults.learner", {"pretrain_pairs": 500})
    ids = [j.job_id for j in expand(parse_config(fewer))]
    assert not set(ids) & {j.job_id for j in expand(parse_config(BASE))}
    spec = expand(parse_config(fewer))[0].spec("/out")
    assert spec["overrides"]["learner"] == {"pretrain_pairs": 500}
    assert cfg.job_id_of_spec(spec) == ids[0]
    assert cfg.job_id_of_spec(dict(spec, overrides={"learner": {"pretrain_pairs": 5000}})) == \
        expand(parse_config(BASE))[0].job_id


def test_learning_config_is_quick_ball_balance_with_500_pairs() -> None:
    quick = expand(load_config("quick_ball_balance"))
    learning = expand(load_config("learning"))
    assert len(learning) == len(quick)
    for q, g in zip(quick, learning, strict=True):
        assert g.settings["learner"] == {**q.settings["learner"], "pretrain_pairs": 500}
        assert g.job_id != q.job_id


def test_quick_config() -> None:
    jobs = expand(load_config("quick"))
    assert len(jobs) == 1 * 2 * 7 * 2
    assert {j.policy for j in jobs} == set(cfg.POLICIES)
    assert {j.network for j in jobs} == {"always", "mixed_scarce"}


def test_overrides_compose_in_order() -> None:
    raw = with_("overrides", [
        {"set": {"learner": {"batch": 64, "lr": 1e-3}, "t_B": 2}},
        {"match": {"policy": "asa"}, "set": {"learner": {"batch": 32}, "policy_params": {
            "threshold": 0.3}}},
        {"match": {"policy": ["asa"], "network": "mixed_scarce", "seed": 1},
         "set": {"t_B": 7, "network_options": {"p_low": 0.2}}},
    ])
    jobs = {(j.network, j.policy, j.seed): j for j in expand(parse_config(raw))}
    rnd = jobs[("always", "random", 0)].settings
    assert rnd["learner"] == {"batch": 64, "lr": 1e-3} and rnd["t_B"] == 2
    assert rnd["policy_params"] == {}
    asa = jobs[("always", "asa", 0)].settings
    assert asa["learner"] == {"batch": 32, "lr": 1e-3}  # merged key by key, later wins
    assert asa["policy_params"] == {"threshold": 0.3} and asa["t_B"] == 2
    last = jobs[("mixed_scarce", "asa", 1)]
    assert last.settings["t_B"] == 7 and last.settings["network_options"] == {"p_low": 0.2}
    assert jobs[("mixed_scarce", "asa", 0)].settings["t_B"] == 2
    spec = last.spec("/out/x", data_dir="/data", threads=1)
    assert spec["overrides"] == {"learner": {"batch": 32, "lr": 1e-3},
                                 "network_options": {"p_low": 0.2},
                                 "policy_params": {"threshold": 0.3}}
    assert json.loads(json.dumps(spec)) == spec
    for key in ("task", "network", "policy", "seed", "n_robots", "n_humans", "steps", "t_T",
                "t_R", "t_B", "backend", "device", "overrides", "data_dir", "out_dir", "job_id"):
        assert key in spec
    assert "fault" not in spec


def test_stage_value_wins_over_overrides() -> None:
    raw = with_("stages", {"n_human": [1, 3]},
                with_("overrides", [{"match": {"policy": "asa"}, "set": {"n_humans": 4}}]))
    jobs = expand(parse_config(raw))
    assert sorted({j.settings["n_humans"] for j in jobs if j.policy == "asa"}) == [1, 3]


def test_skip_ft_without_goals_drops_only_those_cells() -> None:
    raw = with_("skip_ft_without_goals", True, with_("grid.tasks", ["ball_balance", "humanoid"],
                                                     with_("grid.policies", ["ft", "asa"])))
    pairs = {(j.task, j.policy) for j in expand(parse_config(raw))}
    assert pairs == {("ball_balance", "ft"), ("ball_balance", "asa"), ("humanoid", "asa")}


# ----------------------------------------------------------------------------- ids


def test_ids_are_stable_and_follow_the_resolved_config() -> None:
    first = [j.job_id for j in expand(load_config("paper"))]
    again = [j.job_id for j in expand(load_config("paper"))]
    assert first == again
    assert all(re.fullmatch(r"[a-z_]+-[a-z0-9_]+-[a-z_]+-s\d+-[0-9a-f]{8}", i) for i in first)
    assert first[0].startswith("ball_balance-always-random-s0-")

    base = {j.job_id for j in expand(parse_config(BASE))}
    # Key order in the file does not matter.
    reordered = {k: BASE[k] for k in reversed(list(BASE))}
    reordered["defaults"] = dict(reversed(list(BASE["defaults"].items())))
    assert {j.job_id for j in expand(parse_config(reordered))} == base
    # A default that equals the built-in one resolves to the same config: same ids.
    assert {j.job_id for j in expand(parse_config(with_("defaults.t_R", 5)))} == base
    # Any change of a resolved setting changes every affected id, and only those.
    assert not base & {j.job_id for j in expand(parse_config(with_("defaults.steps", 41)))}
    changed = {(j.policy, j.job_id) for j in expand(parse_config(
        with_("overrides", [{"match": {"policy": "asa"}, "set": {"policy_params": {
            "threshold": 0.3}}}])))}
    assert {i for p, i in changed if p == "random"} <= base
    assert not {i for p, i in changed if p == "asa"} & base
    # fault injection is a test knob, not part of a job's identity.
    faulty = with_("overrides", [{"set": {"fault": {"delay_s": 1.0, "raise_error": "x"}}}])
    assert {j.job_id for j in expand(parse_config(faulty))} == base


def test_id_is_the_documented_hash() -> None:
    job = expand(parse_config(BASE))[0]
    table = yaml.safe_load((cfg.POLICY_DIR / f"{job.task}.yaml").read_text())
    section = {k: v for k, v in table.items() if k == job.policy or k not in cfg.POLICIES}
    identity = {"task": job.task, "network": job.network, "policy": job.policy,
                "seed": job.seed, "policy_file": section,
                # without fault (a test knob) and without a precision that computes float32
                # (auto on the CPU), so ids from before the setting hold
                "settings": {k: v for k, v in job.settings.items()
                             if k not in ("fault", "precision")}}
    assert job.settings["precision"] == "auto" and job.settings["device"] == "cpu"
    text = json.dumps(identity, sort_keys=True, separators=(",", ":"))
    assert canonical_json(identity) == text
    digest = hashlib.sha256(text.encode()).hexdigest()[:8]
    assert job.job_id == f"ball_balance-always-random-s0-{digest}"


def test_policy_file_change_changes_the_ids_of_that_policy(tmp_path: Path,
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    base = {j.policy: j.job_id for j in expand(parse_config(BASE)) if j.network == "always"
            and j.seed == 0}
    table = yaml.safe_load((cfg.POLICY_DIR / "ball_balance.yaml").read_text())
    table["asa"]["threshold"] = 0.123
    (tmp_path / "ball_balance.yaml").write_text(yaml.safe_dump(table))
    monkeypatch.setattr(cfg.expansion, "POLICY_DIR", tmp_path)
    now = {j.policy: j.job_id for j in expand(parse_config(BASE)) if j.network == "always"
           and j.seed == 0}
    assert now["random"] == base["random"] and now["asa"] != base["asa"]


@pytest.mark.parametrize("name", ["quick", "ablations", "paper"])
def test_a_jobs_spec_hashes_back_to_its_sweep_id(name, tmp_path):
    # `fleetpipe job` names a job with job_id_of_spec: it must be the sweep's id.
    jobs = expand(load_config(name))
    for job in jobs:
        assert cfg.job_id_of_spec(job.spec(tmp_path)) == job.job_id


def test_job_id_of_spec_changes_with_what_defines_the_experiment(tmp_path):
    job = expand(load_config("quick"))[0]
    spec = job.spec(tmp_path)
    other = dict(spec, overrides={**spec["overrides"], "learner": {"batch": 128}})
    assert cfg.job_id_of_spec(other) != job.job_id
    assert cfg.job_id_of_spec(dict(spec, out_dir="/elsewhere", threads=4)) == job.job_id
    with pytest.raises(ConfigError, match="unknown keys"):
        cfg.job_id_of_spec(dict(spec, overrides={"learnr": {}}))
    with pytest.raises(ConfigError, match="n_robots"):
        cfg.job_id_of_spec(dict(spec, n_robots=0))


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_extends_merges_defaults_grid_and_appends_overrides(tmp_path):
    child = _write(tmp_path / "child.yaml", """
extends: quick_ball_balance
defaults: {steps: 500}
grid: {seeds: [0]}
overrides:
  - match: {policy: fd}
    set: {policy_params: {u_thresh: 0.002}}
""")
    loaded = load_config(child)
    base = load_config("quick_ball_balance")
    assert loaded.name == "child" and loaded.config.description == ""
    assert loaded.config.defaults.steps == 500
    assert loaded.config.defaults.n_robots == base.config.defaults.n_robots  # inherited
    assert loaded.config.grid.seeds == [0]
    assert loaded.config.grid.policies == base.config.grid.policies
    assert len(loaded.config.overrides) == len(base.config.overrides) + 1
    jobs = {(j.network, j.policy): j for j in expand(loaded)}
    assert len(jobs) == len(base.config.grid.networks) * len(base.config.grid.policies)
    # quick_ball_balance's fd override (u_thresh 0.0003, t_W 175) is applied first, the child's wins.
    assert jobs[("always", "fd")].settings["policy_params"]["u_thresh"] == 0.002
    assert jobs[("always", "fd")].settings["policy_params"]["t_W"] == 175
    assert jobs[("always", "fe")].settings["policy_params"]["u_thresh"] == 0.0003
    assert loaded.raw["overrides"][-1]["set"]["policy_params"] == {"u_thresh": 0.002}


def test_extends_errors_name_the_problem(tmp_path):
    missing = _write(tmp_path / "m.yaml", "extends: no_such_config\n")
    with pytest.raises(ConfigError, match="extends: sweep config 'no_such_config' not found"):
        load_config(missing)
    _write(tmp_path / "a.yaml", "extends: b.yaml\n")
    _write(tmp_path / "b.yaml", "extends: a.yaml\n")
    with pytest.raises(ConfigError, match="cycle"):
        load_config(tmp_path / "a.yaml")
    with pytest.raises(ConfigError, match="cycle"):
        load_config(_write(tmp_path / "self.yaml", "extends: self.yaml\n"))
    with pytest.raises(ConfigError, match="extends: expected the name"):
        load_config(_write(tmp_path / "bad.yaml", "extends: [quick]\n"))
    # The merged file is validated like any other: a bad key in the child is refused.
    with pytest.raises(ConfigError, match="stepz"):
        load_config(_write(tmp_path / "typo.yaml", "extends: quick\ndefaults: {stepz: 5}\n"))


def test_extends_looks_beside_the_file_then_configs_never_the_cwd(tmp_path, monkeypatch):
    sub = tmp_path / "sub"
    sub.mkdir()
    _write(sub / "sib.yaml", "extends: quick_ball_balance\ngrid: {seeds: [5]}\n")
    child = _write(sub / "child.yaml", "extends: sib\n")  # bare name of a file beside it
    loaded = load_config(child)
    assert loaded.config.grid.seeds == [5]
    assert loaded.extends == (str((sub / "sib.yaml").resolve()),
                              str(CONFIGS.joinpath("quick_ball_balance.yaml").resolve()))
    _write(tmp_path / "other.yaml", "extends: quick\n")
    monkeypatch.chdir(tmp_path)  # other.yaml is in the working directory, not beside
    with pytest.raises(ConfigError, match="not found beside the file"):
        load_config(_write(sub / "c2.yaml", "extends: other.yaml\n"))
    (sub / "adir").mkdir()
    with pytest.raises(ConfigError, match="not found"):
        load_config(_write(sub / "c3.yaml", "extends: adir\n"))


def test_job_id_of_spec_takes_what_a_job_takes(tmp_path):
    spec = expand(load_config("quick"))[0].spec(tmp_path)
    ids = {cfg.job_id_of_spec(dict(spec, n_humans=0)), cfg.job_id_of_spec(dict(spec, t_T=0)),
           cfg.job_id_of_spec(dict(spec, t_R=0)), cfg.job_id_of_spec(spec)}
    assert len(ids) == 4
    with pytest.raises(ConfigError, match="invalid job settings") as err:
        cfg.job_id_of_spec(dict(spec, t_R=-1))
    assert "t_R" in str(err.value) and "http" not in str(err.value)


def test_paper_calibrated_changes_only_ball_balance_thresholds():
    paper = {j.job_id: j for j in expand(load_config("paper"))}
    calibrated = expand(load_config("paper_calibrated"))
    assert len(calibrated) == len(paper) == 390
    for job in calibrated:
        if job.task != "ball_balance" or job.policy in ("random", "ft"):
            assert job.job_id in paper  # untouched jobs keep the paper's ids
        else:
            assert job.job_id not in paper
            assert job.settings["policy_params"]["u_thresh"] == 0.0005


def test_gpu_backend_without_warp_is_refused_before_any_work(monkeypatch, tmp_path):
    from tasks import backend_gpu
    from workers.job_spec import resolve_spec

    monkeypatch.setattr(backend_gpu, "warp_available", lambda: False)
    path = _write(tmp_path / "g.yaml", "extends: quick\ndefaults: {backend: gpu}\n")
    with pytest.raises(ConfigError, match=r"defaults.backend: backend 'gpu'.*\.\[gpu\]"):
        load_config(path)
    spec = {"task": "ball_balance", "network": "always", "policy": "asa", "seed": 0,
            "out_dir": str(tmp_path), "backend": "gpu"}
    with pytest.raises(ValueError, match="'backend': backend 'gpu' needs MuJoCo Warp"):
        resolve_spec(spec)
    with pytest.raises(ValueError, match="'backend': unknown value 'tpu'"):
        resolve_spec(dict(spec, backend="tpu"))


def test_gpu_calibrated_humanoid_is_paper_gpu_with_the_calibrated_thresholds() -> None:
    # The GPU variant repeats paper_gpu's defaults over the CPU-calibrated file: a change to
    # either must show here, job by job.
    gpu = {(j.task, j.network, j.policy, j.seed): j.settings for j in
           expand(load_config(CONFIGS / "paper_gpu.yaml"))}
    cpu = {(j.task, j.network, j.policy, j.seed): j.settings for j in
           expand(load_config(CONFIGS / "paper_humanoid_calibrated.yaml"))}
    both = expand(load_config(CONFIGS / "paper_gpu_humanoid_calibrated.yaml"))
    assert {(j.task, j.network, j.policy, j.seed) for j in both} == set(gpu)
    changed = 0
    for job in both:
        key = (job.task, job.network, job.policy, job.seed)
        assert job.settings["policy_params"] == cpu[key]["policy_params"]
        assert {k: v for k, v in job.settings.items() if k != "policy_params"} == \
            {k: v for k, v in gpu[key].items() if k != "policy_params"}
        changed += job.settings["policy_params"] != gpu[key]["policy_params"]
        if job.task != "humanoid":
            assert job.settings["policy_params"] == gpu[key]["policy_params"]
    assert changed == 5 * 5 * 3  # humanoid: random, fd, fe, n_asa, asa x 5 networks x 3 seeds
