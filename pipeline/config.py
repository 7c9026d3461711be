"""Sweep configs: the schema, grid expansion and stable job ids.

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
  n_human: [1, 5, 10, 25, 50]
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

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    NonNegativeFloat,
    NonNegativeInt,
    PositiveInt,
    ValidationError,
    create_model,
    field_validator,
    model_validator,
)

from pipeline.paths import CONFIGS
from workers.networks import OPTIONS as NETWORK_OPTIONS

# Valid names (SPEC sections 1, 3, 4, 6). Networks come from workers.networks, which also
# offers links beyond the paper's five.
TASKS: tuple[str, ...] = ("ball_balance", "humanoid", "anymal", "allegro_hand")
GOAL_CONDITIONED_TASKS: tuple[str, ...] = ("allegro_hand", "ball_balance")
NETWORKS: tuple[str, ...] = tuple(NETWORK_OPTIONS)
POLICIES: tuple[str, ...] = ("random", "fd", "fe", "ft", "n_fd", "n_asa", "asa")
GOAL_POLICIES: tuple[str, ...] = ("ft",)
# Ablation stage name -> the job setting it varies.
STAGE_FIELDS: dict[str, str] = {"n_human": "n_humans", "t_T": "t_T", "t_R": "t_R"}
# Settings that merge key by key when overridden (the rest replace).
DICT_SETTINGS: tuple[str, ...] = ("learner", "network_options", "policy_params", "fault")
# Settings -> the key of the job spec's `overrides` the job reads (workers/fleet.py).
# Settings a job spec carries as top-level fields (Job.spec and job_id_of_spec agree on them).
SPEC_FIELDS: tuple[str, ...] = ("n_robots", "n_humans", "steps", "t_T", "t_R", "t_B",
                                "backend", "device")
SPEC_OVERRIDE_KEYS: dict[str, str] = {"learner": "learner", "network_options": "network",
                                      "policy_params": "policy"}
POLICY_DIR = CONFIGS / "policies"

TaskName = Literal["ball_balance", "humanoid", "anymal", "allegro_hand"]
NetworkName = Literal[NETWORKS]  # type: ignore[valid-type]
PolicyName = Literal["random", "fd", "fe", "ft", "n_fd", "n_asa", "asa"]
StageName = Literal["n_human", "t_T", "t_R"]


class ConfigError(ValueError):
    """A sweep config that cannot run; the message names the field, the value and why."""


class Strict(BaseModel):
    """No type coercion, no unknown keys (listed with the valid ones), immutable."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)

    @model_validator(mode="before")
    @classmethod
    def _reject_unknown_keys(cls, data: Any) -> Any:
        if isinstance(data, dict):
            unknown = [k for k in data if k not in cls.model_fields]
            if unknown:
                raise ValueError(f"unknown key(s) {', '.join(map(repr, unknown))}; "
                                 f"valid keys: {', '.join(cls.model_fields)}")
        return data


def _unique(values: list) -> list:
    repeated = sorted({v for v in values if values.count(v) > 1}, key=str)
    if repeated:
        raise ValueError(f"repeated value(s) {repeated}")
    return values


def _as_list(value: Any) -> Any:
    return [value] if isinstance(value, str | int) and not isinstance(value, bool) else value


def _json_ready(value: dict[str, Any]) -> dict[str, Any]:
    try:
        json.dumps(value, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise ValueError(f"must hold plain JSON values (numbers, strings, lists, mappings): {e}") from e
    return value


def _device(value: str) -> str:
    if not re.fullmatch(r"cpu|auto|cuda(:\d+)?", value):
        raise ValueError(f"device {value!r} is not one of cpu, cuda, cuda:<index>, auto")
    return value


Options = Annotated[dict[str, Any], BeforeValidator(lambda v: {} if v is None else v)]


class Fault(Strict):
    """Fault injection for tests, applied by the sweep's worker wrapper around the job."""

    raise_error: str | None = Field(None, description="raise InjectedFault(message) "
                                       "instead of running the job")
    crash_process: NonNegativeInt = Field(0, description="kill the worker process on each of "
                                          "the job's first k starts (Ray retries it)")
    delay_s: NonNegativeFloat = Field(0.0, description="sleep this long before the job")


class JobSettings(Strict):
    """One job's parameters (SPEC section 1 defaults). Times are in fleet steps."""

    n_robots: PositiveInt = 100
    n_humans: NonNegativeInt = 5  # 0: no humans (the fleet never trains)
    steps: PositiveInt = 10_000
    t_T: NonNegativeInt = 5
    t_R: NonNegativeInt = 5
    t_B: NonNegativeInt = 5
    backend: Literal["cpu", "gpu"] = "cpu"
    device: Annotated[str, AfterValidator(_device)] = "cpu"
    learner: Options = Field(default_factory=dict, description="workers.learner.LearnerConfig fields")
    network_options: Options = Field(default_factory=dict, description="make_network options")
    policy_params: Options = Field(default_factory=dict, description="on top of "
                                   "configs/policies/<task>.yaml, for the job's policy")
    fault: Fault | None = None

    check_json = field_validator("learner", "network_options", "policy_params")(_json_ready)


def _optional(info: Any) -> Any:
    """The field's type with its constraints, or None."""
    inner = Annotated[(info.annotation, *info.metadata)] if info.metadata else info.annotation
    return inner | None


# The same fields, every one optional and unset by default: what an override may set.
SettingsPatch = create_model(
    "SettingsPatch", __base__=Strict,
    __validators__={"check_json": field_validator("learner", "network_options",
                                                  "policy_params")(_json_ready)},
    **{name: (_optional(info), None) for name, info in JobSettings.model_fields.items()},
)


def _names(kind: Any) -> Any:
    return Annotated[list[kind] | None, BeforeValidator(_as_list)]


class Match(Strict):
    """Which jobs an override applies to: each given axis must match (a value or a list)."""

    task: _names(TaskName) = None
    network: _names(NetworkName) = None
    policy: _names(PolicyName) = None
    seed: _names(NonNegativeInt) = None

    def matches(self, task: str, network: str, policy: str, seed: int) -> bool:
        return all(allowed is None or value in allowed for allowed, value in (
            (self.task, task), (self.network, network), (self.policy, policy),
            (self.seed, seed)))


class Override(Strict):
    """Settings for the jobs that `match` selects (an empty match selects every job)."""

    match: Match = Field(default_factory=Match)
    set: SettingsPatch  # type: ignore[valid-type]


class Grid(Strict):
    """The job axes: every combination of one value of each is a job."""

    tasks: Annotated[list[TaskName], Field(min_length=1)]
    networks: Annotated[list[NetworkName], Field(min_length=1)]
    policies: Annotated[list[PolicyName], Field(min_length=1)]
    seeds: Annotated[list[NonNegativeInt], Field(min_length=1)]

    check_unique = field_validator("tasks", "networks", "policies", "seeds")(_unique)


class SweepConfig(Strict):
    """A sweep file (the module docstring shows one)."""

    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]+$")] | None = None
    description: str = ""
    defaults: JobSettings = Field(default_factory=JobSettings)
    grid: Grid
    skip_ft_without_goals: bool = False
    overrides: list[Override] = Field(default_factory=list)
    stages: dict[StageName, Annotated[list[PositiveInt], Field(min_length=1)]] = Field(
        default_factory=dict)

    @field_validator("stages")
    @classmethod
    def _stage_values_unique(cls, stages: dict[str, list[int]]) -> dict[str, list[int]]:
        for name, values in stages.items():
            try:
                _unique(values)
            except ValueError as e:
                raise ValueError(f"stage {name!r}: {e}") from None
        return stages

    @model_validator(mode="after")
    def _ft_needs_goals(self) -> SweepConfig:
        goalless = [t for t in self.grid.tasks if t not in GOAL_CONDITIONED_TASKS]
        if "ft" in self.grid.policies and goalless and not self.skip_ft_without_goals:
            raise ValueError(
                f"grid.policies: policy 'ft' needs a goal-conditioned task "
                f"({', '.join(GOAL_CONDITIONED_TASKS)}), but grid.tasks has "
                f"{', '.join(goalless)}; drop 'ft' from grid.policies or set "
                f"skip_ft_without_goals: true")
        return self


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
            "overrides": {SPEC_OVERRIDE_KEYS[k]: s[k] for k in SPEC_OVERRIDE_KEYS if s[k]},
            "data_dir": str(data_dir) if data_dir is not None else None,
            "out_dir": str(out_dir),
            "threads": threads,
            "progress": False,
        }
        if s["fault"]:
            spec["fault"] = s["fault"]
        return spec


@dataclass(frozen=True)
class LoadedConfig:
    config: SweepConfig
    name: str
    path: Path | None
    raw: dict[str, Any]  # the mapping that was validated (extends already merged in)
    extends: tuple[str, ...] = ()  # the base files `extends` pulled in, nearest first


# ----------------------------------------------------------------------------- loading


class _UniqueKeyLoader(yaml.SafeLoader):
    """yaml.SafeLoader that rejects a key given twice in one mapping (else the last wins
    silently)."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        seen: set = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"key {key!r} appears twice", key_node.start_mark)
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


def _loc(loc: Iterable[Any]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif part in ("[key]",):
            out += " (key)"
        elif str(part).startswith(("literal[", "list[", "function-", "constrained-str")):
            continue  # pydantic's names for union members / wrapped validators
        else:
            out += f".{part}" if out else str(part)
    return out or "(top level)"


def format_validation_error(err: ValidationError, source: str) -> str:
    """One line per problem: `field: what is wrong (got value)`."""
    lines = [f"{source}: invalid sweep config:"]
    for e in err.errors():
        msg = e["msg"].removeprefix("Value error, ")
        got = e.get("input")
        show = e["type"] not in ("value_error", "missing") and not isinstance(got, dict | list)
        where = f"{_loc(e['loc'])}: " if e["loc"] else ""  # model-level messages name the field
        lines.append(f"  {where}{msg}" + (f" (got {got!r})" if show else ""))
    return "\n".join(lines)


def _read_yaml(path: Path) -> Any:
    what = "a sweep config is a YAML file such as configs/quick.yaml"
    if path.is_dir():
        raise ConfigError(f"{path} is a folder, not a sweep config ({what})")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"{path} is not a text file ({what})") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read it: {e.strerror or e}") from None
    try:
        return yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML: {e}") from None


def _extended(raw: dict[str, Any], source: str, base_dir: Path,
              seen: tuple[Path, ...] = (), chain: list[Path] | None = None) -> dict[str, Any]:
    """`raw` with its `extends: BASE` resolved: BASE's mapping (itself resolved), then this
    file's keys on top. `overrides` are appended after BASE's (so this file's win), and
    `defaults` and `grid` merge key by key; every other key replaces BASE's."""
    if "extends" not in raw:
        return raw
    target = raw["extends"]
    if not isinstance(target, str) or not target:
        raise ConfigError(f"{source}: extends: expected the name or path of a sweep config, "
                          f"got {target!r}")
    # Beside the extending file first, then a name in configs/; never the working directory.
    candidates = [base_dir / target, base_dir / f"{target}.yaml", CONFIGS / target,
                  CONFIGS / f"{target}.yaml"]
    found = [c for c in candidates if c.is_file()]
    if not found:
        known = ", ".join(sorted(p.stem for p in CONFIGS.glob("*.yaml")))
        raise ConfigError(f"{source}: extends: sweep config {target!r} not found beside the "
                          f"file ({base_dir}) or in configs/ (which has: {known})")
    path = found[0].resolve()
    if chain is not None:
        chain.append(path)
    if path in seen:
        chain = " -> ".join(str(p) for p in (*seen, path))
        raise ConfigError(f"{source}: extends: a cycle ({chain})")
    base = _read_yaml(path)
    if not isinstance(base, dict):
        raise ConfigError(f"{path}: a sweep config must be a mapping, got {type(base).__name__}")
    base = _extended(base, str(path), path.parent, (*seen, path), chain)
    # A child never inherits its base's name or description: they would mislabel it.
    merged = {k: v for k, v in base.items() if k not in ("name", "description")}
    for key, value in raw.items():
        if key == "extends":
            continue
        if key == "overrides" and isinstance(value, list):
            merged[key] = list(base.get(key) or []) + value
        elif key in ("defaults", "grid") and isinstance(value, dict) \
                and isinstance(base.get(key), dict):
            merged[key] = _merge(base[key], value)
        else:
            merged[key] = value
    return merged


def parse_config(raw: Any, source: str = "<config>", name: str | None = None,
                 base_dir: Path | None = None) -> LoadedConfig:
    """Validate a parsed YAML mapping and resolve every job (all cross-field checks).
    `extends` is looked up beside the file (base_dir), then in configs/."""
    if not isinstance(raw, dict):
        raise ConfigError(f"{source}: a sweep config must be a mapping, got {type(raw).__name__}")
    raw = _extended(raw, source, base_dir or CONFIGS, ())
    try:
        config = SweepConfig.model_validate(raw)
    except ValidationError as e:
        raise ConfigError(format_validation_error(e, source)) from None
    loaded = LoadedConfig(config=config, name=config.name or name or "sweep", path=None, raw=raw)
    try:
        expand(loaded)  # every stage: catches per-job problems before anything runs
    except ConfigError as e:
        raise ConfigError(f"{source}: invalid sweep config:\n  {e}") from None
    return loaded


def resolve_config_path(config: str | Path) -> Path:
    """A path, or a bare name of a file in configs/ (`quick` -> configs/quick.yaml)."""
    path = Path(config)
    if path.exists():
        return path
    for candidate in (CONFIGS / path, CONFIGS / f"{path}.yaml"):
        if candidate.is_file():
            return candidate
    known = ", ".join(sorted(p.stem for p in CONFIGS.glob("*.yaml")))
    raise ConfigError(f"sweep config {str(config)!r} not found (configs/ has: {known})")


def load_config(config: str | Path) -> LoadedConfig:
    """Read and validate a sweep file (a path or a name in configs/)."""
    path = resolve_config_path(config)
    raw = _read_yaml(path)
    chain: list[Path] = []
    if isinstance(raw, dict) and "extends" in raw:  # a file that extends itself is a cycle
        raw = _extended(raw, str(path), path.parent, (path.resolve(),), chain)
    loaded = parse_config(raw, source=str(path), name=path.stem, base_dir=path.parent)
    return LoadedConfig(config=loaded.config, name=loaded.name, path=path.resolve(),
                        raw=loaded.raw, extends=tuple(str(p) for p in chain))


# ----------------------------------------------------------------------------- expansion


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
    axes, the settings (without `fault`, a test knob) and the policy's per-task section."""
    identity = {"task": task, "network": network, "policy": policy, "seed": seed,
                "settings": {k: v for k, v in settings.items() if k != "fault"},
                "policy_file": policy_section}
    digest = hashlib.sha256(canonical_json(identity).encode()).hexdigest()[:8]
    return f"{task}-{network}-{policy}-s{seed}-{digest}"


def job_id_of_spec(spec: dict[str, Any]) -> str:
    """The id a sweep gives the job that `spec` (a `workers.run_job` spec, e.g. from
    `fleetpipe job`) describes: its settings validated as a sweep's, hashed with the
    policy's per-task section exactly as `expand` does, so one experiment has one id."""
    overrides = spec.get("overrides") or {}
    by_spec_key = {v: k for k, v in SPEC_OVERRIDE_KEYS.items()}
    unknown = sorted(set(overrides) - set(by_spec_key))
    if unknown:
        raise ConfigError(f"overrides: unknown keys {unknown}; valid: {sorted(by_spec_key)}")
    fields = {k: spec[k] for k in SPEC_FIELDS if spec.get(k) is not None}
    fields.update({by_spec_key[k]: v for k, v in overrides.items()})
    try:
        settings = JobSettings(**fields).model_dump()
    except ValidationError as e:
        raise ConfigError(format_validation_error(e, "job spec").replace(
            "invalid sweep config", "invalid job settings")) from None
    task, policy = spec["task"], spec["policy"]
    table = _policy_table(task)
    source = {k: f"overrides.{k}" if k in by_spec_key.values() else k for k in settings}
    _check_job(task, spec["network"], policy, settings, source, "this job", table)
    section = _policy_section(table, policy)
    return job_id_for(task, spec["network"], policy, int(spec["seed"]), settings, section)


def _merge(base: dict[str, Any], patch: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in patch.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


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
                value = _merge(settings[key] or {}, value)
            settings[key] = value
            source[key] = f"overrides[{i}].set.{key}"
    if stage is not None:
        name, value = stage
        settings[STAGE_FIELDS[name]] = value
        source[STAGE_FIELDS[name]] = f"stages.{name}"
    if settings["fault"] is not None:
        settings["fault"] = Fault(**settings["fault"]).model_dump()
    return settings, source


def _check_job(task: str, network: str, policy: str, settings: dict[str, Any],
               source: dict[str, str], where: str, policy_table: dict | None) -> None:
    """Cross-field rules of one resolved job; raises ConfigError naming the field."""
    if settings["n_humans"] > settings["n_robots"]:
        raise ConfigError(
            f"{source['n_humans']}: n_humans {settings['n_humans']} > n_robots "
            f"{settings['n_robots']} ({source['n_robots']}) for {where}; need n_humans <= n_robots")
    if settings["backend"] == "gpu":
        from tasks.backend_gpu import warp_available

        if not warp_available():
            raise ConfigError(f"{source['backend']}: backend 'gpu' ({where}) needs MuJoCo Warp; "
                              f"install it with pip install -e '.[gpu]' or use backend 'cpu'")
    if policy in GOAL_POLICIES and task not in GOAL_CONDITIONED_TASKS:
        raise ConfigError(f"policy {policy!r} on task {task!r} ({where}): {policy} needs a "
                          f"goal-conditioned task ({', '.join(GOAL_CONDITIONED_TASKS)})")
    valid_options = NETWORK_OPTIONS[network]
    unknown = [k for k in settings["network_options"] if k not in valid_options]
    if unknown:
        elsewhere = sorted({n for n, opts in NETWORK_OPTIONS.items() for k in unknown if k in opts})
        hint = (f"; {', '.join(elsewhere)} take(s) it: scope it with an override "
                f"`match: {{network: ...}}`" if elsewhere else "")
        raise ConfigError(f"{source['network_options']}: unknown option(s) {unknown} for "
                          f"network {network!r} ({where}); valid: "
                          f"{', '.join(valid_options) or '(none)'}{hint}")
    if policy_table is not None and isinstance(policy_table.get(policy), dict):
        valid_params = policy_table[policy]
        unknown = [k for k in settings["policy_params"] if k not in valid_params]
        if unknown:
            raise ConfigError(
                f"{source['policy_params']}: unknown hyperparameter(s) {unknown} for policy "
                f"{policy!r} on {task} ({where}); valid: {', '.join(valid_params)}")


def _check_learner(settings: dict[str, Any], source: dict[str, str], where: str) -> None:
    from workers.learner import LearnerConfig  # imports torch: only when learner is overridden

    try:
        LearnerConfig(**settings["learner"])
    except ValidationError as e:
        problems = []
        for x in e.errors():
            text = "unknown key" if x["type"] == "extra_forbidden" else x["msg"]
            problems.append(f"{source['learner']}.{_loc(x['loc'])}: {text} "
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
