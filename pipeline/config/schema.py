"""The sweep file's schema: valid names (from the registries), the pydantic models, and
the error type and wording every config problem is reported in.

The names come from the registries (tasks.base, workers.allocation, workers.networks) and a
job's settings from `workers.job_spec.JobSettings`, so adding a task, policy or network
needs no change here.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    BeforeValidator,
    Field,
    NonNegativeInt,
    PositiveInt,
    ValidationError,
    create_model,
    field_validator,
    model_validator,
)

from tasks.base import TASKS, task_info
from workers.allocation import GOAL_POLICIES, POLICIES
from workers.job_spec import Fault, JobSettings, Strict, json_ready
from workers.networks import NETWORK_NAMES as NETWORKS

__all__ = ["GOAL_CONDITIONED_TASKS", "GOAL_POLICIES", "NETWORKS", "POLICIES",
           "ROBOTS_PER_HUMAN", "STAGES", "STAGE_FIELDS", "TASKS", "ConfigError", "Fault", "Grid",
           "JobSettings", "LoadedConfig", "Match", "Override", "Stage", "SettingsPatch", "Strict", "SweepConfig", "format_validation_error"]

GOAL_CONDITIONED_TASKS: tuple[str, ...] = tuple(sorted(t for t in TASKS
                                                       if task_info(t).goal_conditioned))
ROBOTS_PER_HUMAN = 20  # the scale stage: N robots, N / 20 humans (the paper's 100 and 5)


@dataclass(frozen=True)
class Stage:
    """An ablation stage: the job setting it varies (`field`; "learner.<field>": a
    LearnerConfig field) and, for a stage whose value sets more than one setting, the
    others it derives from the value (`derived`: value -> {setting: value}). `check`
    says why a value cannot be the stage's (None: it can), `valid` the values it takes.
    `learner` (task, resolved settings with the stage's own applied) -> the LearnerConfig
    keys the stage sets on top of the job's learner (the scale stage's sizing rule)."""

    field: str
    derived: Callable[[int], dict[str, int]] | None = None
    check: Callable[[int], str | None] | None = None
    valid: str = "positive integers"
    learner: Callable[[str, dict[str, Any]], dict[str, Any]] | None = None

    def settings(self, value: int) -> dict[str, int]:
        """{setting: value} of one stage value, its own field first."""
        return {self.field: value, **(self.derived(value) if self.derived else {})}


def _fleet_size_problem(n: int) -> str | None:
    if n <= 0 or n % ROBOTS_PER_HUMAN:
        return (f"N = {n} is not a positive multiple of {ROBOTS_PER_HUMAN} (a value N sets "
                f"n_robots = N and n_humans = N / {ROBOTS_PER_HUMAN})")
    return None


def _fleet_sized_learner(task: str, settings: dict[str, Any]) -> dict[str, Any]:
    """The scale stage's learner keys: `workers.learner_sizing.fleet_learner` of the job's
    fleet and configured learner (rules.md#learner-fleet-scale)."""
    from workers.learner_sizing import fleet_learner  # imports torch: only for this stage

    return fleet_learner(task, settings["n_robots"], settings["n_humans"], settings["steps"],
                         settings["learner"])


# Ablation stage name -> its Stage. `scale` (beyond the paper): one value N sets the fleet,
# n_robots = N and n_humans = N / 20, so the paper's ratio of 20 robots per human holds, and
# sizes the learner for it (rules.md#learner-fleet-scale).
STAGES: dict[str, Stage] = {
    "n_human": Stage("n_humans"), "t_T": Stage("t_T"), "t_R": Stage("t_R"),
    "pretrain_pairs": Stage("learner.pretrain_pairs"),
    "scale": Stage("n_robots", derived=lambda n: {"n_humans": n // ROBOTS_PER_HUMAN},
                   check=_fleet_size_problem,
                   valid=f"positive multiples of {ROBOTS_PER_HUMAN} (e.g. 100, 1000, 10000)",
                   learner=_fleet_sized_learner),
}
# Ablation stage name -> the job setting it varies (for `scale`: n_robots, n_humans follows).
STAGE_FIELDS: dict[str, str] = {name: stage.field for name, stage in STAGES.items()}

TaskName = Literal[TASKS]  # type: ignore[valid-type]
NetworkName = Literal[NETWORKS]  # type: ignore[valid-type]
PolicyName = Literal[POLICIES]  # type: ignore[valid-type]
StageName = Literal[tuple(STAGE_FIELDS)]  # type: ignore[valid-type]


class ConfigError(ValueError):
    """A sweep config that cannot run; the message names the field, the value and why."""


def _unique(values: list) -> list:
    repeated = sorted({v for v in values if values.count(v) > 1}, key=str)
    if repeated:
        raise ValueError(f"repeated value(s) {repeated}")
    return values


def _as_list(value: Any) -> Any:
    return [value] if isinstance(value, str | int) and not isinstance(value, bool) else value


def _optional(info: Any) -> Any:
    """The field's type with its constraints, or None."""
    inner = Annotated[(info.annotation, *info.metadata)] if info.metadata else info.annotation
    return inner | None


# The same fields, every one optional and unset by default: what an override may set.
SettingsPatch = create_model(
    "SettingsPatch", __base__=Strict,
    __validators__={"check_json": field_validator("learner", "network_options",
                                                  "policy_params")(json_ready)},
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

    @field_validator("stages", mode="before")
    @classmethod
    def _stage_values_valid(cls, stages: Any) -> Any:
        """The integer values of a stage with its own rule (`Stage.check`), before the
        generic checks, so that a bad value is told with the stage's valid values."""
        for name, values in (stages.items() if isinstance(stages, dict) else ()):
            stage = STAGES.get(name)
            if stage is None or stage.check is None or not isinstance(values, list):
                continue
            for i, value in enumerate(values):
                problem = (stage.check(value) if isinstance(value, int)
                           and not isinstance(value, bool) else None)
                if problem:
                    raise ValueError(f"stages.{name}[{i}]: {problem}; valid values of stage "
                                     f"{name!r}: {stage.valid}")
        return stages

    @model_validator(mode="after")
    def _goal_policies_need_goals(self) -> SweepConfig:
        goalless = [t for t in self.grid.tasks if t not in GOAL_CONDITIONED_TASKS]
        for policy in (p for p in self.grid.policies if p in GOAL_POLICIES):
            if goalless and not self.skip_ft_without_goals:
                raise ValueError(
                    f"grid.policies: policy {policy!r} needs a goal-conditioned task "
                    f"({', '.join(GOAL_CONDITIONED_TASKS)}), but grid.tasks has "
                    f"{', '.join(goalless)}; drop {policy!r} from grid.policies or set "
                    f"skip_ft_without_goals: true")
        return self


@dataclass(frozen=True)
class LoadedConfig:
    config: SweepConfig
    name: str
    path: Path | None
    raw: dict[str, Any]  # the mapping that was validated (extends already merged in)
    extends: tuple[str, ...] = ()  # the base files `extends` pulled in, nearest first


def field_path(loc: Iterable[Any]) -> str:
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
        where = f"{field_path(e['loc'])}: " if e["loc"] else ""  # model-level messages name the field
        if where and msg.startswith((f"{where[:-2]}.", f"{where[:-2]}[")):
            where = ""  # a validator that names the field below its own (stages.scale[1])
        lines.append(f"  {where}{msg}" + (f" (got {got!r})" if show else ""))
    return "\n".join(lines)
