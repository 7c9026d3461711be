"""The learner's settings: `LearnerConfig` (rules.md#learner defaults), the per-task defaults
and the compute dtype a precision setting resolves to (read by the job spec's checks, the
pack planner and the learner itself, `workers.learner` / `workers.pack_learner`).
"""

from __future__ import annotations

from typing import Literal

import torch
from pydantic import BaseModel, ConfigDict, Field, model_validator

from tasks.demos import DEMO_PAIRS, DEMO_STEPS
from workers.precisions import PRECISIONS

# Per-task learner defaults (rules.md#learner; elsewhere the field defaults apply):
# - allegro_hand pretrains its critics for 5000 steps instead of 500.
# - ball_balance pretrains its safety critic like the other tasks (the reference does not,
#   which leaves the risk at the untrained critic's 0.5), with a faster target during
#   pretraining: with the Polyak rate 2e-4 of rules.md#safety-critic the target barely moves
#   in 500 steps, so a safe state's target stays 0.5 x 0.5 and the median risk of safe states
#   only falls to 0.26, above the paper's ASA threshold 0.21. Measured on the 5000 demo
#   states after BC pretraining (seed 0): median risk 0.510 untrained, 0.258 after 500 steps
#   at Polyak 2e-4, 0.221 after 2000, 0.102 after 500 at 0.005, 0.011 after 500 at 0.02 (the
#   states before a violation: 0.991). docs/benchmarks.md has the in-job numbers.
TASK_LEARNER_DEFAULTS: dict[str, dict[str, object]] = {
    "allegro_hand": {"critic_pretrain_steps": 5000},
    "ball_balance": {"critic_pretrain_steps": 500, "critic_pretrain_polyak": 0.02},
}


class LearnerConfig(BaseModel):
    """Hyperparameters of the learner. Defaults are those of rules.md#learner."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    members: int = Field(5, ge=1, description="ensemble members")
    hidden: int = Field(256, ge=1, description="width of both hidden layers (actor)")
    lr: float = Field(3e-4, gt=0, description="Adam learning rate of the actor")
    batch: int = Field(512, ge=1, description="minibatch per member / per critic step")
    pretrain_batch: int | None = Field(
        None, ge=1, description="minibatch of pretrain() and pretrain_critic() (None: batch); "
        "the scale stage keeps it at the paper's 512 while it scales `batch` with the "
        "humans (rules.md#learner-fleet-scale), so every fleet size starts from the same "
        "pretrained policy and critics")
    iters_per_step: int = Field(2, ge=0, description="update() iterations per fleet step")
    pretrain_steps: int = Field(1000, ge=0, description="BC gradient steps in pretrain()")
    pretrain_pairs: int = Field(
        DEMO_PAIRS, ge=DEMO_STEPS, description="expert (state, action) pairs a job pretrains "
        "on (rules.md#learner-pretraining: 5000), from ceil(pairs / 50) fresh worlds x 50 steps "
        "(tasks.demos.pretraining_pairs); fewer pairs, a weaker robot policy")
    pretrain_data_in_dataset: bool = Field(
        True, description="the pretraining pairs stay in the human dataset (DAgger aggregates)")
    bootstrap: Literal["poisson", "bernoulli", "none"] = Field(
        "poisson", description="per-member inclusion of each human sample (workers.ensemble)")
    normalize_obs: bool = Field(True, description="fit obs mean/std on the first demos")
    obs_clip: float = Field(10.0, gt=0, description="normalised obs are clipped to +-obs_clip")
    std_floor: float = Field(1e-3, gt=0, description="smallest std used by the normaliser")
    human_capacity: int = Field(65536, ge=1, description="initial rows of the human dataset "
                                "(it doubles when full)")

    critic_hidden: int = Field(256, ge=1, description="width of the critics' hidden layers")
    critic_lr: float = Field(3e-4, gt=0, description="Adam learning rate of the critics")
    critic_pretrain_steps: int = Field(500, ge=0, description="pretrain_critic() steps "
                                       "(rules.md#safety-critic: allegro_hand 5000)")
    critic_pretrain_polyak: float | None = Field(
        None, gt=0, le=1, description="Polyak rate of the critics' targets during "
        "pretrain_critic() (None: polyak); ball_balance 0.02 (TASK_LEARNER_DEFAULTS)")
    gamma_risk: float = Field(0.5, ge=0, le=1, description="safety critic discount")
    gamma_goal: float = Field(0.999, ge=0, le=1, description="goal critic discount")
    polyak: float = Field(2e-4, gt=0, le=1, description="target <- (1-polyak) target + polyak online")
    violating_fraction: float = Field(0.25, ge=0, le=1, description="share of each safety "
                                      "batch drawn from violating transitions (when any)")
    success_fraction: float = Field(0.1, ge=0, le=1, description="share of each goal batch "
                                    "drawn from successful transitions (when any)")
    violation_terminal: bool = Field(True, description="a violation ends the bootstrap")
    replay_capacity: int = Field(1_000_000, ge=1, description="critic transitions kept (ring; "
                                 "Recovery RL's 1e6: all of a 100-robot, 10,000-step job)")
    event_capacity: int = Field(100_000, ge=1, description="violating / successful "
                                "transitions kept for oversampling (rings)")
    precision: Literal[PRECISIONS] = Field(  # type: ignore[valid-type]
        "float32", description="how the networks compute; bfloat16 is autocast-like "
        "(weights, gradients, Adam state and outputs stay float32); tf32: float32 tensors, "
        "TF32 tensor-core matmuls (CUDA only; refused on the CPU). auto: the device's "
        "default, tf32 on CUDA, float32 on the CPU. A job sets it through its own "
        "`precision` setting (workers.job_spec), not as a learner key")
    fused_adam: bool = Field(True, description="torch Adam's fused kernel (else foreach) in "
                             "the one-job critics module (workers.critics.TwinQCritics); the "
                             "fleet engine's learner steps its own stacked Adam "
                             "(workers.stacked_banks.StackedAdam) and does not read it")

    @model_validator(mode="after")
    def _check(self) -> LearnerConfig:
        if self.event_capacity > self.replay_capacity:
            raise ValueError(f"event_capacity ({self.event_capacity}) must not exceed "
                             f"replay_capacity ({self.replay_capacity})")
        return self

    @classmethod
    def for_task(cls, task: str, **overrides: object) -> LearnerConfig:
        """The defaults (rules.md#learner) with the task's own (TASK_LEARNER_DEFAULTS), then
        `overrides`."""
        return cls(**{**TASK_LEARNER_DEFAULTS.get(task, {}), **overrides})


def precision_name(precision: str, device: torch.device) -> str:
    """What `precision` computes in on `device`: float32, tf32 or bfloat16. auto is the
    device's default: tf32 on CUDA, float32 on the CPU (on every CPU: bfloat16, about 2x
    faster with AMX, is asked for by name). tf32 on the CPU is refused: the CPU has no
    TF32 matmuls, and a job that says tf32 must compute in it."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    if precision == "auto":
        return "tf32" if device.type == "cuda" else "float32"
    if precision == "tf32" and device.type != "cuda":
        raise ValueError(f"precision 'tf32' needs a CUDA device, not {device.type}: use "
                         "float32 (or auto) there")
    return precision


def resolve_precision(precision: str, device: torch.device) -> torch.dtype:
    """The dtype the networks' matmuls take for `precision` on `device` (`precision_name`):
    bfloat16 for bfloat16, else float32 (tf32 is float32 tensors, `set_matmul_precision`)."""
    return torch.bfloat16 if precision_name(precision, device) == "bfloat16" else torch.float32


def set_matmul_precision(name: str, device: torch.device) -> None:
    """Set this process's CUDA float32 matmuls for a learner of precision `name`: TF32
    tensor cores for tf32, IEEE float32 otherwise (also undoing an earlier pack's tf32 in a
    reused worker process). A switch of the whole process: packs never mix precisions
    (`workers.pack.pack_group`). CPU matmuls are never touched."""
    if device.type != "cuda":
        return
    matmul = torch.backends.cuda.matmul
    if hasattr(torch._C, "_get_fp32_precision_getter"):  # torch >= 2.9: the new API only
        matmul.fp32_precision = "tf32" if name == "tf32" else "ieee"
    else:  # older torch
        matmul.allow_tf32 = name == "tf32"
