"""One job's settings: their defaults (rules.md#defaults), their types and the cross-field rules.

The sweep config (`pipeline.config`: `defaults` and every override's `set` are
`JobSettings` fields), `fleetpipe job` (its option defaults) and the worker
(`resolve_spec`, once per job) all read this module, so a job means the same thing however
it is started. `job_problems` holds the rules that involve several fields or a registry
(n_humans <= n_robots, gpu needs MuJoCo Warp, a policy that needs goal risk needs a
goal-conditioned task, network options, policy hyperparameters); each caller words the
place of a problem its own way (a sweep names the YAML key, the worker the spec field).

A job spec (the JSON-ready dict `workers.fleet.run_job` takes) carries the settings in
`SPEC_FIELDS` as top-level keys and the dict settings under `overrides`, by the same names
as in sweep files (`OVERRIDE_SETTINGS`), plus `task, network, policy, seed, out_dir` and the run options in
`RUN_DEFAULTS`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    NonNegativeFloat,
    NonNegativeInt,
    PositiveInt,
    field_validator,
    model_validator,
)

from tasks.demos import DEMO_PAIRS
from tasks.env import BACKENDS
from workers.precisions import PRECISIONS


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


def json_ready(value: dict[str, Any]) -> dict[str, Any]:
    """`value` if it holds plain JSON values only (what a job id can hash)."""
    import json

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
BackendName = Literal[BACKENDS]  # type: ignore[valid-type]


class Fault(Strict):
    """Fault injection for tests, applied by the sweep's worker wrapper around the job."""

    raise_error: str | None = Field(None, description="raise InjectedFault(message) "
                                       "instead of running the job")
    crash_process: NonNegativeInt = Field(0, description="kill the worker process on each of "
                                          "the job's first k starts (Ray retries it)")
    delay_s: NonNegativeFloat = Field(0.0, description="sleep this long before the job")


# Learner settings added after job ids were first published: at their default value they
# are left out of a job's settings (and so of its id), so existing sweep folders keep
# their ids and `learner: {pretrain_pairs: 5000}` is the default job.
ID_NEUTRAL_LEARNER_DEFAULTS: dict[str, Any] = {"pretrain_pairs": DEMO_PAIRS}


def without_id_neutral_defaults(learner: dict[str, Any] | None) -> dict[str, Any]:
    """`learner` without the keys of ID_NEUTRAL_LEARNER_DEFAULTS that sit at their default."""
    return {k: v for k, v in (learner or {}).items()
            if not (k in ID_NEUTRAL_LEARNER_DEFAULTS and v == ID_NEUTRAL_LEARNER_DEFAULTS[k])}


def precision_on_device(precision: str, device: str) -> str:
    """The precision a job's `precision` setting stands for on its `device` setting: auto is
    tf32 on cuda[:i] and float32 on cpu; on device auto it stays auto (known at run time)."""
    if precision != "auto":
        return precision
    if device.startswith("cuda"):
        return "tf32"
    return "float32" if device == "cpu" else "auto"


def id_settings(settings: dict[str, Any]) -> dict[str, Any]:
    """What of a job's resolved settings its id hashes: all but `fault` (a test knob), with
    `precision` as it stands on the job's device (`precision_on_device`) and left out where
    that is float32, the only precision before the setting existed: CPU jobs and float32
    CUDA jobs keep their ids, and auto and tf32 on CUDA are one job."""
    out = {k: v for k, v in settings.items() if k != "fault"}
    if "precision" in out:
        precision = precision_on_device(out.pop("precision"), str(out.get("device", "cpu")))
        if precision != "float32":
            out["precision"] = precision
    return out


class JobSettings(Strict):
    """One job's parameters (defaults: rules.md#defaults). Times are in fleet steps."""

    n_robots: PositiveInt = 100
    n_humans: NonNegativeInt = 5  # 0: no humans (the fleet never trains)
    steps: PositiveInt = 10_000
    t_T: NonNegativeInt = 5
    t_R: NonNegativeInt = 5
    t_B: NonNegativeInt = 5
    backend: BackendName = "cpu"
    device: Annotated[str, AfterValidator(_device)] = "cpu"
    precision: Literal[PRECISIONS] = Field(  # type: ignore[valid-type]
        "auto", description="the learner's matmul precision: auto (tf32 on CUDA, float32 on "
        "the CPU), float32, tf32 (CUDA only) or bfloat16")
    learner: Options = Field(default_factory=dict, description="workers.learner.LearnerConfig fields")
    network_options: Options = Field(default_factory=dict, description="make_network options")
    policy_params: Options = Field(default_factory=dict, description="on top of "
                                   "configs/policies/<task>.yaml, for the job's policy")
    fault: Fault | None = None

    check_json = field_validator("learner", "network_options", "policy_params")(json_ready)

    @field_validator("learner")
    @classmethod
    def _id_neutral_defaults(cls, learner: dict[str, Any]) -> dict[str, Any]:
        if "precision" in learner:
            raise ValueError("precision is a job setting of its own: set `precision: "
                             f"{learner['precision']}` beside `learner`, not in it")
        return without_id_neutral_defaults(learner)


# Settings a job spec carries as top-level fields.
SPEC_FIELDS: tuple[str, ...] = ("n_robots", "n_humans", "steps", "t_T", "t_R", "t_B",
                                "backend", "device", "precision")
# Dict settings a job spec carries under `overrides`, by their setting names (workers/job.py
# reads them there).
OVERRIDE_SETTINGS: tuple[str, ...] = ("learner", "network_options", "policy_params")
# Settings that merge key by key when a sweep overrides them (the rest replace).
DICT_SETTINGS: tuple[str, ...] = ("learner", "network_options", "policy_params", "fault")
SETTING_DEFAULTS: dict[str, Any] = JobSettings().model_dump()
# How a job runs, not what it computes (never part of a job id).
RUN_DEFAULTS: dict[str, Any] = {
    # torch and MuJoCo threads: 1, since two torch threads collapse when another process
    # shares the cores (docs/benchmarks.md, Learner); sweeps set it to --cpus-per-job.
    "threads": 1,
    "data_dir": None,
    "progress": None,  # None = a progress bar only on a terminal
    "signals": False,  # also write signals.json: quantiles of u, r, g (workers/signal_log.py)
    "signals_at": None,  # {signal: [values]}: signals.json also gives the shares at these
    # A pack's allocation on this many forked processes (0: the pack's own process;
    # workers/pack_allocation.py); a pack reads its first job's. Sweeps set it per pack.
    "allocation_workers": 0,
    # On CUDA, the pack's per-step forward (policy, signals, expert labels) and its learner
    # update each replayed as one CUDA graph (workers/update_graph.py; False: kernel by
    # kernel); a pack reads its first job's. The same arithmetic either way.
    "cuda_graphs": True,
    # Benchmarks only (`fleetpipe bench sweep --open-gate`): every job's learner trains
    # from the first step, as if its gate (rules.md#learner-gate) were passed, so that a
    # short bench steps at a whole run's training load. It changes what the jobs learn.
    "bench_open_gate": False,
}
# What `resolve_spec` fills into a spec that lacks a field.
JOB_DEFAULTS: dict[str, Any] = {**{k: SETTING_DEFAULTS[k] for k in SPEC_FIELDS},
                                **RUN_DEFAULTS, "overrides": {}}
REQUIRED: tuple[str, ...] = ("task", "network", "policy", "seed", "out_dir")


def settings_of_spec(spec: dict[str, Any]) -> dict[str, Any]:
    """The `JobSettings` (as a dict, defaults filled) that a job spec describes; raises
    ValueError for unknown `overrides` keys, pydantic's ValidationError for bad values."""
    overrides = spec.get("overrides") or {}
    unknown = sorted(set(overrides) - set(OVERRIDE_SETTINGS))
    if unknown:
        raise ValueError(f"overrides: unknown keys {unknown}; valid: {list(OVERRIDE_SETTINGS)}")
    fields = {k: spec[k] for k in SPEC_FIELDS if spec.get(k) is not None}
    fields.update(overrides)
    if spec.get("fault") is not None:
        fields["fault"] = spec["fault"]
    return JobSettings(**fields).model_dump()


@dataclass(frozen=True)
class Problem:
    """A rule a job's settings break. `field` is the setting at fault, `related` other
    settings the rule reads; `message` says what is wrong, `hint` what to do."""

    field: str
    message: str
    related: tuple[str, ...] = ()
    hint: str = ""


def job_problems(task: str, network: str, policy: str, settings: dict[str, Any],
                 policy_table: dict[str, Any] | None = None) -> list[Problem]:
    """Every cross-field rule that the job (task, network, policy, resolved `settings`)
    breaks, in a fixed order; `policy_table` is configs/policies/<task>.yaml as read (None:
    not checked). Names must already be valid (the registries)."""
    from tasks.base import TASKS, task_info
    from workers.allocation import policy_info
    from workers.networks import OPTIONS as NETWORK_OPTIONS

    problems = []
    if settings["n_humans"] > settings["n_robots"]:
        problems.append(Problem("n_humans", f"n_humans {settings['n_humans']} > n_robots "
                                f"{settings['n_robots']}", ("n_robots",),
                                "need n_humans <= n_robots"))
    if settings["backend"] == "gpu":
        from tasks.backend_gpu import warp_available

        if not warp_available():
            problems.append(Problem("backend", "backend 'gpu' needs MuJoCo Warp", (),
                                    "install it with pip install -e '.[gpu]' or use "
                                    "backend 'cpu'"))
    if settings.get("precision") == "tf32" and settings["device"] == "cpu":
        problems.append(Problem("precision", "precision 'tf32' needs a CUDA device (TF32 is "
                                "a tensor-core format)", ("device",),
                                "use float32 or auto on the CPU, or device cuda"))
    if policy_info(policy).needs_goal_risk and not task_info(task).goal_conditioned:
        goals = ", ".join(t for t in sorted(TASKS) if task_info(t).goal_conditioned)
        problems.append(Problem("policy", f"policy {policy!r} on task {task!r}: {policy} "
                                f"needs a goal-conditioned task ({goals})"))
    valid_options = NETWORK_OPTIONS[network]
    unknown = [k for k in settings["network_options"] if k not in valid_options]
    if unknown:
        elsewhere = sorted({n for n, opts in NETWORK_OPTIONS.items() for k in unknown if k in opts})
        hint = (f"; {', '.join(elsewhere)} take(s) it: scope it with an override "
                f"`match: {{network: ...}}`" if elsewhere else "")
        problems.append(Problem("network_options", f"unknown option(s) {unknown} for network "
                                f"{network!r}", (), f"valid: "
                                f"{', '.join(valid_options) or '(none)'}{hint}"))
    if policy_table is not None and isinstance(policy_table.get(policy), dict):
        valid_params = policy_table[policy]
        unknown = [k for k in settings["policy_params"] if k not in valid_params]
        if unknown:
            problems.append(Problem("policy_params", f"unknown hyperparameter(s) {unknown} "
                                    f"for policy {policy!r} on {task}", (),
                                    f"valid: {', '.join(valid_params)}"))
    return problems


class ResolvedSpec(dict):
    """A job spec that `resolve_spec` filled and checked: a plain dict (JSON, pickling) whose
    type says the checks ran, so that the engine does not run them again."""


def resolve_spec(spec: dict[str, Any]) -> ResolvedSpec:
    """`spec` with `JOB_DEFAULTS` filled in, checked by this module's rules (the ones a sweep
    config applies too); raises ValueError naming the field. A `ResolvedSpec` comes back as a
    copy, unchecked: the checks run once per job."""
    if isinstance(spec, ResolvedSpec):
        return ResolvedSpec(spec)
    from pydantic import ValidationError

    from tasks.base import TASKS
    from workers.allocation import POLICIES, load_task_hyperparams
    from workers.networks import NETWORK_NAMES

    missing = [k for k in REQUIRED if k not in spec]
    if missing:
        raise ValueError(f"job spec is missing required field(s): {', '.join(missing)}")
    resolved = {**JOB_DEFAULTS, **spec}
    if not isinstance(resolved["seed"], int) or isinstance(resolved["seed"], bool):
        raise ValueError(f"job spec field 'seed' must be an integer, got {resolved['seed']!r}")
    for key, valid in (("task", TASKS), ("network", NETWORK_NAMES), ("policy", POLICIES),
                       ("backend", BACKENDS)):
        if resolved[key] not in valid:
            raise ValueError(f"job spec field {key!r}: unknown value {resolved[key]!r}; "
                             f"valid: {', '.join(valid)}")
    try:
        settings = settings_of_spec(resolved)
    except ValidationError as e:
        first = e.errors()[0]
        field = ".".join(str(part) for part in first["loc"])
        raise ValueError(f"job spec field {field!r}: {first['msg']} (got "
                         f"{first.get('input')!r})") from None
    try:
        table = load_task_hyperparams(resolved["task"])
    except FileNotFoundError:
        table = None
    for problem in job_problems(resolved["task"], resolved["network"], resolved["policy"],
                                settings, table):
        raise ValueError(f"job spec field {spec_field(problem.field)!r}: {problem.message}"
                         + (f"; {problem.hint}" if problem.hint else ""))
    if settings["learner"]:  # before any work: a bad learner setting is an input error
        from workers.learner_config import LearnerConfig

        try:
            LearnerConfig.for_task(resolved["task"], **settings["learner"])
        except ValidationError as e:
            first = e.errors()[0]
            field = ".".join(str(part) for part in first["loc"])
            text = "unknown key" if first["type"] == "extra_forbidden" else first["msg"]
            raise ValueError(f"job spec field 'overrides.learner.{field}': {text} (got "
                             f"{first.get('input')!r}); valid learner keys: "
                             f"{', '.join(LearnerConfig.model_fields)}") from None
    return ResolvedSpec(resolved)


def spec_field(setting: str) -> str:
    """Where a job spec keeps `setting`: `overrides.<setting>` for a dict setting, else the
    top-level field of that name."""
    return f"overrides.{setting}" if setting in OVERRIDE_SETTINGS else setting


def job_label(spec: dict[str, Any]) -> str:
    """`<task>-<network>-<policy>-s<seed>`: the name of a job run without an id. Sweeps and
    `fleetpipe job` pass the hashed id of `pipeline.config.job_id_for` instead."""
    return f"{spec['task']}-{spec['network']}-{spec['policy']}-s{spec['seed']}"
