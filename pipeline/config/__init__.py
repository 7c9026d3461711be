"""Sweep configs: the schema (`schema.py`), reading files (`loading.py`), grid expansion and
stable job ids (`expansion.py`); this package re-exports what the driver and tests use.

A sweep file (configs/*.yaml) is validated in full before any job runs:

```yaml
name: quick                    # optional; default: the file name
defaults: {n_robots: 100, n_humans: 5, steps: 10000, t_T: 5, t_R: 5, t_B: 5}
grid:                          # the jobs: tasks x networks x policies x seeds
  tasks: [ball_balance]
  networks: [always, mixed_scarce]
  policies: [random, fd, fe, ft, n_fd, n_asa, asa]
  seeds: [0, 1]
skip_ft_without_goals: false   # true: drop FT on tasks without goals instead of an error
overrides:                     # applied in order to the jobs they match; later ones win
  - match: {task: ball_balance, policy: [asa, n_asa]}
    set: {policy_params: {threshold: 0.3}, learner: {batch: 256}}
stages:                        # ablations: each stage varies one axis over the grid
  n_human: [1, 5, 10, 25, 50]  # (scale: [100, 1000, 10000] sets n_robots = N, n_humans = N/20)
```

`extends: paper` (a file beside this one, with or without `.yaml`, else a name in configs/)
starts from another sweep file: its `defaults` and `grid` merge key by key with this file's;
its `overrides` come first and this file's are appended (applied later, so they win; a base
override cannot be removed, only overridden); every other key (`stages`,
`skip_ft_without_goals`) is replaced whole; the name and description are never inherited.
Mind that an override always beats `defaults`: a base's override still applies when this
file changes a default it touches. The merged mapping is validated as one file.

A job's settings are the defaults, then every matching override (dict-valued settings
`learner`, `network_options`, `policy_params`, `fault` merge key by key, the rest replace),
then the stage value. Per-task policy hyperparameters live in configs/policies/<task>.yaml
and are read by the job; `policy_params` only overrides them. The job id is a hash of the
canonical JSON of everything that decides a job's numbers (the resolved settings and that
task's policy file), with a readable prefix: `ball_balance-always-asa-s0-1a2b3c4d`.
"""

from pipeline.config.expansion import (
    POLICY_DIR,
    Job,
    canonical_json,
    expand,
    job_id_for,
    job_id_of_spec,
    merge_settings,
)
from pipeline.config.loading import load_config, parse_config, resolve_config_path
from pipeline.config.schema import (
    GOAL_CONDITIONED_TASKS,
    GOAL_POLICIES,
    NETWORKS,
    POLICIES,
    ROBOTS_PER_HUMAN,
    STAGE_FIELDS,
    STAGES,
    TASKS,
    ConfigError,
    Fault,
    Grid,
    JobSettings,
    LoadedConfig,
    Match,
    Override,
    SettingsPatch,
    Stage,
    SweepConfig,
    format_validation_error,
)

__all__ = [
    "GOAL_CONDITIONED_TASKS", "GOAL_POLICIES", "NETWORKS", "POLICIES", "POLICY_DIR",
    "ROBOTS_PER_HUMAN", "STAGES", "STAGE_FIELDS", "TASKS", "ConfigError", "Fault", "Grid", "Job",
    "JobSettings", "LoadedConfig", "Match", "Override", "SettingsPatch", "Stage", "SweepConfig",
    "canonical_json",
    "expand", "format_validation_error", "job_id_for", "job_id_of_spec", "load_config",
    "merge_settings", "parse_config", "resolve_config_path",
]
