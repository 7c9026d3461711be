"""Expansion: a validated config -> its jobs, each with its resolved settings and stable id.

A job's settings are the defaults, then every matching override (dict-valued settings merge
key by key, the rest replace), then the stage value (the settings its `Stage` sets: the
scale stage's N sets n_robots and n_humans, then sizes the learner for that fleet:
`workers.learner_sizing.fleet_learner`, rules.md#learner-fleet-scale);
`workers.job_spec.job_problems` checks each resolved job. The job id is `<task>-<network>-<policy>-s<seed>-<hash8>`, the hash over
the canonical JSON of everything that decides a job's numbers (the resolved settings and
that policy's section of configs/policies/<task>.yaml): `job_id_for`, `job_id_of_spec`.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from pipeline.config.schema import (
    GOAL_CONDITIONED_TASKS,
    GOAL_POLICIES,
    POLICIES,
    STAGES,
    ConfigError,
    Fault,
    LoadedConfig,
    SweepConfig,
    field_path,
    format_validation_error,
)
from tasks.paths import CONFIGS
from workers.job_spec import (
    DICT_SETTINGS,
    OVERRIDE_SETTINGS,
    SPEC_FIELDS,
    Problem,
    id_settings,
    job_problems,
    settings_of_spec,
    without_id_neutral_defaults,
)

POLICY_DIR = CONFIGS / "policies"


def merge_settings(base: dict[str, Any], patch: dict[str, Any]) -> dict[str, Any]:
    """`base` with `patch` on top; mappings merge key by key (recursively)."""
    out = dict(base)
    for key, value in patch.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge_settings(out[key], value)
        else:
            out[key] = value
    return out


@dataclass(frozen=True)
class Job:
    """One resolved cell of the grid. `stages` maps each ablation stage that holds this job
    to its value there (one job can belong to several stages: their shared default)."""

    job_id: str
    task: str
    network: str
    policy: str
    seed: int
    settings: dict[str, Any]
    stages: dict[str, int] = field(default_factory=dict)

    def spec(self, out_dir: str | Path, data_dir: str | Path | None = None,
             threads: int | None = None) -> dict[str, Any]:
        """The plain, JSON-ready dict handed to `workers.fleet.run_job`."""
        s = self.settings
        spec: dict[str, Any] = {
            "job_id": self.job_id, "task": self.task, "network": self.network,
            "policy": self.policy, "seed": self.seed,
            **{k: s[k] for k in SPEC_FIELDS},
            "overrides": {k: s[k] for k in OVERRIDE_SETTINGS if s[k]},
            "data_dir": str(data_dir) if data_dir is not None else None,
            "out_dir": str(out_dir),
            "threads": threads,
            "progress": False,
        }
        if s["fault"]:
            spec["fault"] = s["fault"]
        return spec


def canonical_json(value: Any) -> str:
    """Sorted keys, no spaces, no NaN: the same value always gives the same text."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), ensure_ascii=True,
                      allow_nan=False)


def _policy_table(task: str) -> dict[str, Any] | None:
    """configs/policies/<task>.yaml ({policy: {hyperparameter: value}}), None if absent."""
    from workers.allocation import load_task_hyperparams

    try:
        return load_task_hyperparams(task, POLICY_DIR)
    except FileNotFoundError:
        return None


def _policy_section(table: dict[str, Any] | None, policy: str) -> dict[str, Any] | None:
    """What of a policy table a job's id covers: its policy's section and shared keys."""
    if not table:
        return None
    return {k: v for k, v in table.items() if k == policy or k not in POLICIES}


def job_id_for(task: str, network: str, policy: str, seed: int, settings: dict[str, Any],
               policy_section: Any = None) -> str:
    """`<task>-<network>-<policy>-s<seed>-<hash8>`, the hash over the canonical JSON of the
    axes, the settings (`workers.job_spec.id_settings`: without `fault`, a test knob, and
    without a float32 precision) and the policy's per-task section."""
    identity = {"task": task, "network": network, "policy": policy, "seed": seed,
                "settings": id_settings(settings),
                "policy_file": policy_section}
    digest = hashlib.sha256(canonical_json(identity).encode()).hexdigest()[:8]
    return f"{task}-{network}-{policy}-s{seed}-{digest}"


def job_id_of_spec(spec: dict[str, Any]) -> str:
    """The id a sweep gives the job that `spec` (a `workers.run_job` spec, e.g. from
    `fleetpipe job`) describes: its settings validated as a sweep's, hashed with the
    policy's per-task section exactly as `expand` does, so one experiment has one id."""
    try:
        settings = settings_of_spec(spec)
    except ValidationError as e:
        raise ConfigError(format_validation_error(e, "job spec").replace(
            "invalid sweep config", "invalid job settings")) from None
    except ValueError as e:
        raise ConfigError(str(e)) from None
    task, policy = spec["task"], spec["policy"]
    table = _policy_table(task)
    source = {k: f"overrides.{k}" if k in OVERRIDE_SETTINGS else k for k in settings}
    _check_job(task, spec["network"], policy, settings, source, "this job", table)
    section = _policy_section(table, policy)
    return job_id_for(task, spec["network"], policy, int(spec["seed"]), settings, section)


def _resolve(config: SweepConfig, task: str, network: str, policy: str, seed: int,
             stage: tuple[str, int] | None) -> tuple[dict[str, Any], dict[str, str]]:
    """Settings of one job and, per setting, where its value came from."""
    settings = config.defaults.model_dump()
    source = {k: f"defaults.{k}" for k in settings}
    for i, override in enumerate(config.overrides):
        if not override.match.matches(task, network, policy, seed):
            continue
        for key, value in override.set.model_dump(exclude_unset=True).items():
            if key in DICT_SETTINGS and value is not None:
                value = merge_settings(settings[key] or {}, value)
            settings[key] = value
            source[key] = f"overrides[{i}].set.{key}"
    if stage is not None:
        name, value = stage
        for path, setting in STAGES[name].settings(value).items():
            group, _, key = path.partition(".")
            settings[group] = {**(settings[group] or {}), key: setting} if key else setting
            source[group] = f"stages.{name}"
        sized = _stage_learner(name, task, settings)
        if sized:
            settings["learner"] = {**(settings["learner"] or {}), **sized}
    settings["learner"] = without_id_neutral_defaults(settings["learner"])
    if settings["fault"] is not None:
        settings["fault"] = Fault(**settings["fault"]).model_dump()
    return settings, source


def _stage_learner(name: str, task: str, settings: dict[str, Any]) -> dict[str, Any]:
    """The learner keys stage `name` sets on a job (`Stage.learner`). A learner the config
    gives wrong is left as it is: `_check_learner` then refuses it naming its YAML key."""
    rule = STAGES[name].learner
    if rule is None:
        return {}
    try:
        return rule(task, settings)
    except ValidationError:
        return {}
    except ValueError as e:
        raise ConfigError(f"stages.{name}: {e}") from None


def _check_job(task: str, network: str, policy: str, settings: dict[str, Any],
               source: dict[str, str], where: str, policy_table: dict | None) -> None:
    """The job spec's cross-field rules on one resolved job; raises ConfigError naming the
    YAML key each problem comes from."""
    for problem in job_problems(task, network, policy, settings, policy_table):
        raise ConfigError(_worded(problem, source, where))


def _worded(problem: Problem, source: dict[str, str], where: str) -> str:
    """`<yaml key>: <what> (<related keys>) for <job>; <hint>`."""
    related = ", ".join(source[k] for k in problem.related)
    return (f"{source.get(problem.field, 'grid.policies')}: {problem.message}"
            + (f" ({related})" if related else "") + f" for {where}"
            + (f"; {problem.hint}" if problem.hint else ""))


def _check_learner(settings: dict[str, Any], source: dict[str, str], where: str) -> None:
    from workers.learner import LearnerConfig  # imports torch: only when learner is overridden

    try:
        LearnerConfig(**settings["learner"])
    except ValidationError as e:
        problems = []
        for x in e.errors():
            text = "unknown key" if x["type"] == "extra_forbidden" else x["msg"]
            problems.append(f"{source['learner']}.{field_path(x['loc'])}: {text} "
                            f"(got {x.get('input')!r})")
        valid = ", ".join(LearnerConfig.model_fields)
        raise ConfigError(f"{'; '.join(problems)} for {where}; valid learner keys: {valid}") from None


def expand(loaded: LoadedConfig | SweepConfig, stage: str | None = None) -> list[Job]:
    """The jobs of a config, in a stable order: grid order, stage by stage. With `stages`,
    the jobs are grid x each stage's values (or only `stage`'s); without, the grid. A job
    shared by stages (same resolved settings) appears once with every stage it is in."""
    config = loaded.config if isinstance(loaded, LoadedConfig) else loaded
    if stage is not None and stage not in config.stages:
        have = ", ".join(config.stages) or "none"
        raise ConfigError(f"--stage {stage!r}: this config has no such stage (stages: {have})")
    if config.stages:
        names = [stage] if stage is not None else list(config.stages)
        variants: list[tuple[str, int] | None] = [(n, v) for n in names for v in config.stages[n]]
    else:
        variants = [None]
    tables = {task: _policy_table(task) for task in config.grid.tasks}
    jobs: dict[str, Job] = {}
    learner_checked: set[str] = set()
    g = config.grid
    for variant in variants:
        for task in g.tasks:
            for network in g.networks:
                for policy in g.policies:
                    if (policy in GOAL_POLICIES and task not in GOAL_CONDITIONED_TASKS
                            and config.skip_ft_without_goals):
                        continue
                    for seed in g.seeds:
                        settings, source = _resolve(config, task, network, policy, seed, variant)
                        where = f"job {task}/{network}/{policy}/seed {seed}" + (
                            f", stage {variant[0]}={variant[1]}" if variant else "")
                        table = tables[task]
                        _check_job(task, network, policy, settings, source, where, table)
                        if settings["learner"]:
                            key = canonical_json(settings["learner"])
                            if key not in learner_checked:
                                _check_learner(settings, source, where)
                                learner_checked.add(key)
                        section = _policy_section(table, policy)
                        job_id = job_id_for(task, network, policy, seed, settings, section)
                        job = jobs.get(job_id) or Job(job_id, task, network, policy, seed,
                                                      settings)
                        if variant is not None:
                            job.stages[variant[0]] = variant[1]
                        jobs[job_id] = job
    return list(jobs.values())
