"""The learner (SPEC section 5): the robot policy pi_R and the allocation signals.

- pi_R: an ensemble of `members` MLPs (obs -> hidden -> hidden -> act, ReLU, tanh scaled to
  the action bounds), trained by behaviour cloning (MSE, Adam) on the human dataset, each
  member on its own bootstrap buffer (`workers.ensemble`). The robot acts with the ensemble
  mean.
- uncertainty u = mean over action dims of the ensemble variance / max_var, with
  max_var = mean(((high - low) / 2)^2), the largest variance actions in bounds can have;
  so u is in [0, 1].
- risk r = max(Q1, Q2)(s, a) of the Q-risk safety critic; goal risk g = 1 - min(Q1, Q2)(s, a)
  of the goal critic (Fleet-ThriftyDAgger only) (`workers.critics`).

Units inside the learner: observations are normalised with mean/std fitted once on the first
demonstrations (`normalize_obs`, then frozen so that the networks' input distribution does
not drift under them) and clipped to +-`obs_clip`; actions are expressed in units of half the
action range, a_n = (a - centre) / half_range in [-1, 1]. The BC loss is the MSE in those
units (so every action dimension weighs the same whatever its range), and the critics read
[s_n, a_n].

Conventions of the critic transitions (`add_transitions`): row k is (s, a) -> s' with
`violation[k]` = 1 if s' violates the constraint, `done[k]` = 1 if the episode ended at s'
(timeout, success or reset), `success[k]` = 1 if the task's success fired at s'. A violation
is terminal for both critics and a success is terminal for the goal critic (Recovery RL and
ThriftyDAgger end the episode there), so targets stay in [0, 1]; set
`violation_terminal=False` to bootstrap through violations as the literal SPEC formula does.

Observation normalisation is on by default. The networks compute in float32 by default, so
that every x86 CPU gives the same digits; `precision="auto"` computes the hidden layers in
bfloat16 on CPUs with AMX (faster there, digits that depend on the CPU), float32 elsewhere;
what those choices were measured to give is in docs/benchmarks.md ("Learner",
"Reproducibility").

Everything random draws from two torch.Generators seeded from `seed` (initialisation on the
CPU, so that weights do not depend on the device; sampling on the device): the same seed and
the same calls give bit-identical results on CPU at a fixed thread count (and on CUDA, as
far as tested).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field, model_validator

from workers.critics import CriticHead, TransitionReplay, TwinQCritics, adam_kernel_options
from workers.ensemble import BatchedMLP, BootstrapDataset

# Per-task learner defaults (SPEC section 5; elsewhere the field defaults apply):
# - allegro_hand pretrains its critics for 5000 steps instead of 500.
# - ball_balance pretrains its safety critic like the other tasks (the reference does not,
#   which leaves the risk at the untrained critic's 0.5), with a faster target during
#   pretraining: with SPEC's Polyak 2e-4 the target barely moves in 500 steps, so a safe
#   state's target stays 0.5 x 0.5 and the median risk of safe states only falls to 0.26,
#   above the paper's ASA threshold 0.21. Measured on the 5000 demo states after BC
#   pretraining (seed 0): median risk 0.510 untrained, 0.258 after 500 steps at Polyak 2e-4,
#   0.221 after 2000, 0.102 after 500 at 0.005, 0.011 after 500 at 0.02 (the states before
#   a violation: 0.991). docs/benchmarks.md has the in-job numbers.
TASK_LEARNER_DEFAULTS: dict[str, dict[str, object]] = {
    "allegro_hand": {"critic_pretrain_steps": 5000},
    "ball_balance": {"critic_pretrain_steps": 500, "critic_pretrain_polyak": 0.02},
}


class LearnerConfig(BaseModel):
    """Hyperparameters of the learner. Defaults are SPEC section 5's."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    members: int = Field(5, ge=1, description="ensemble members")
    hidden: int = Field(256, ge=1, description="width of both hidden layers (actor)")
    lr: float = Field(3e-4, gt=0, description="Adam learning rate of the actor")
    batch: int = Field(512, ge=1, description="minibatch per member / per critic step")
    iters_per_step: int = Field(2, ge=0, description="update() iterations per fleet step")
    pretrain_steps: int = Field(1000, ge=0, description="BC gradient steps in pretrain()")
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
                                       "(SPEC: allegro_hand 5000)")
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
    precision: Literal["auto", "float32", "bfloat16"] = Field(
        "float32", description="dtype the networks compute in; bfloat16 is autocast-like "
        "(weights, gradients, Adam state and outputs stay float32). auto: bfloat16 on CPUs "
        "with AMX (2x faster there, same BC quality), else float32; the default float32 "
        "gives the same digits on every x86 CPU")
    fused_adam: bool = Field(True, description="Adam's fused kernel (else foreach)")

    @model_validator(mode="after")
    def _check(self) -> LearnerConfig:
        if self.event_capacity > self.replay_capacity:
            raise ValueError(f"event_capacity ({self.event_capacity}) must not exceed "
                             f"replay_capacity ({self.replay_capacity})")
        return self

    @classmethod
    def for_task(cls, task: str, **overrides: object) -> LearnerConfig:
        """SPEC defaults with the task's own (TASK_LEARNER_DEFAULTS), then `overrides`."""
        return cls(**{**TASK_LEARNER_DEFAULTS.get(task, {}), **overrides})


def resolve_precision(precision: str, device: torch.device) -> torch.dtype:
    """The compute dtype for `precision` on `device`. "auto" picks bfloat16 only where the
    hardware multiplies it natively and it pays: CPUs with AMX tiles (Sapphire Rapids and
    later). On CUDA the learner's small matmuls are launch-bound, so auto keeps float32."""
    if precision == "float32":
        return torch.float32
    if precision == "bfloat16":
        return torch.bfloat16
    if precision != "auto":
        raise ValueError(f"precision must be auto, float32 or bfloat16, got {precision!r}")
    if device.type == "cpu":
        has_amx = getattr(torch.cpu, "_is_amx_tile_supported", None)
        if has_amx is not None and bool(has_amx()):
            return torch.bfloat16
    return torch.float32


class Learner:
    """Ensemble robot policy + safety critic (+ goal critic) and the signals they give.

    obs_dim D, act_dim A; act_low/act_high (A,) action bounds; `goal_critic=True` adds the
    Fleet-ThriftyDAgger goal critic. `device` is any torch device ("cpu", "cuda", "cuda:1").
    All array arguments are numpy (or array-like) float arrays with a leading batch axis.
    """

    def __init__(self, obs_dim: int, act_dim: int, act_low: np.ndarray, act_high: np.ndarray,
                 config: LearnerConfig | None = None, device: str | torch.device = "cpu",
                 seed: int = 0, goal_critic: bool = False) -> None:
        if int(obs_dim) < 1 or int(act_dim) < 1:
            raise ValueError(f"obs_dim and act_dim must be >= 1, got {obs_dim}, {act_dim}")
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        self.config = config if config is not None else LearnerConfig()
        self.device = torch.device(device)
        self.seed = int(seed)
        low = np.asarray(act_low, dtype=np.float64).reshape(-1)
        high = np.asarray(act_high, dtype=np.float64).reshape(-1)
        if low.shape != (self.act_dim,) or high.shape != (self.act_dim,):
            raise ValueError(f"act_low/act_high must have shape ({self.act_dim},), got "
                             f"{low.shape} / {high.shape}")
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and np.all(high > low)):
            raise ValueError(f"action bounds must be finite with high > low, got low={low}, "
                             f"high={high}")
        self.act_low_np, self.act_high_np = low.astype(np.float32), high.astype(np.float32)
        half = (high - low) / 2
        self.max_var = float(np.mean(half**2))
        dev = self.device
        self._act_low = torch.as_tensor(self.act_low_np, device=dev)
        self._act_high = torch.as_tensor(self.act_high_np, device=dev)
        self._centre = torch.as_tensor((high + low) / 2, dtype=torch.float32, device=dev)
        self._half = torch.as_tensor(half, dtype=torch.float32, device=dev)

        cfg = self.config
        # Two independent streams derived from the seed: init (CPU) and sampling (device).
        init_seed, sample_seed = np.random.SeedSequence(self.seed).generate_state(2)
        self._init_gen = torch.Generator().manual_seed(int(init_seed))
        self._gen = torch.Generator(device=dev).manual_seed(int(sample_seed))
        compute_dtype = resolve_precision(cfg.precision, dev)
        self.precision = "bfloat16" if compute_dtype == torch.bfloat16 else "float32"

        self.actor = BatchedMLP(cfg.members, [self.obs_dim, cfg.hidden, cfg.hidden,
                                              self.act_dim], self._init_gen,
                                compute_dtype).to(dev)
        self.actor_optimizer = torch.optim.Adam(
            self.actor.parameters(), lr=cfg.lr, **adam_kernel_options(dev, cfg.fused_adam))
        critic_in = self.obs_dim + self.act_dim
        heads = [CriticHead("safety", cfg.gamma_risk, "max")]
        if goal_critic:
            heads.append(CriticHead("goal", cfg.gamma_goal, "min"))
        # Safety (and goal) critic in one bank: one batched step trains both.
        self.critics = TwinQCritics(heads, critic_in, cfg.critic_hidden, cfg.critic_lr,
                                    cfg.polyak, self._init_gen, dev, compute_dtype,
                                    cfg.fused_adam)
        self.has_goal_critic = bool(goal_critic)
        self.human = BootstrapDataset(cfg.members, self.obs_dim, self.act_dim, cfg.bootstrap,
                                      self._gen, dev, cfg.human_capacity)
        self.replay = TransitionReplay(self.obs_dim, self.act_dim, cfg.replay_capacity,
                                       cfg.event_capacity, dev)
        self._obs_mean = torch.zeros(self.obs_dim, device=dev)
        self._obs_inv_std = torch.ones(self.obs_dim, device=dev)
        self.normalizer_fitted = False
        self.updates_done = 0  # update() iterations run so far
        self.fleet_samples = 0  # human samples added by add_human_data (not pretraining)

    # ----------------------------------------------------------------- input checking
    def _tensor(self, name: str, x: object, width: int | None, rows: int | None = None
                ) -> torch.Tensor:
        """(k, width) float32 tensor on the device (or (k,) when width is None)."""
        arr = np.asarray(x, dtype=np.float32)
        expected = "(k,)" if width is None else f"(k, {width})"
        if (width is None and arr.ndim != 1) or (width is not None and
                                                 (arr.ndim != 2 or arr.shape[1] != width)):
            raise ValueError(f"{name} must have shape {expected}, got {arr.shape}")
        if rows is not None and arr.shape[0] != rows:
            raise ValueError(f"{name} has {arr.shape[0]} rows, expected {rows} (as obs)")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} contains NaN or inf")
        return torch.from_numpy(np.ascontiguousarray(arr)).to(self.device)

    # ------------------------------------------------------------------ normalisation
    def fit_normalizer(self, obs: np.ndarray) -> None:
        """Fit the observation mean/std on obs (k, D), k >= 2; later calls are ignored."""
        if self.normalizer_fitted or not self.config.normalize_obs:
            return
        o = self._tensor("obs", obs, self.obs_dim)
        if o.shape[0] < 2:
            raise ValueError(f"fit_normalizer needs >= 2 observations, got {o.shape[0]}")
        o64 = o.double()
        self._obs_mean = o64.mean(dim=0).float()
        std = o64.std(dim=0, unbiased=False).clamp(min=self.config.std_floor)
        self._obs_inv_std = (1.0 / std).float()
        self.normalizer_fitted = True

    def _norm_obs(self, obs: torch.Tensor) -> torch.Tensor:
        clip = self.config.obs_clip
        return ((obs - self._obs_mean) * self._obs_inv_std).clamp_(-clip, clip)

    def _norm_act(self, act: torch.Tensor) -> torch.Tensor:
        return (act - self._centre) / self._half

    # ---------------------------------------------------------------------- the policy
    def _member_actions_n(self, obs_n: torch.Tensor) -> torch.Tensor:
        """(E, B, A) member actions in [-1, 1] units at normalised obs (B, D) or (E, B, D)."""
        return torch.tanh(self.actor(obs_n))

    @staticmethod
    def _mean_var(members: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Ensemble mean and population variance over axis 0. Shifted by member 0 so that
        identical members give exactly their common value and exactly zero variance."""
        dev = members - members[0]
        mean_dev = dev.mean(dim=0)
        return members[0] + mean_dev, (dev - mean_dev).square().mean(dim=0)

    def _policy_mean_n(self, obs_n: torch.Tensor) -> torch.Tensor:
        return self._mean_var(self._member_actions_n(obs_n))[0]

    def act(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """obs (N, D) -> (actions (N, A) float32, ensemble mean within [low, high];
        uncertainty (N,) float64 in [0, 1], the mean over action dims of the ensemble
        variance (in action units squared) divided by max_var)."""
        with torch.inference_mode():
            o = self._norm_obs(self._tensor("obs", obs, self.obs_dim))
            mean_n, var_n = self._mean_var(self._member_actions_n(o))
            actions = torch.clamp(self._centre + self._half * mean_n, self._act_low,
                                  self._act_high)
            uncertainty = (var_n * self._half.square()).mean(dim=1) / self.max_var
            return actions.cpu().numpy(), uncertainty.double().cpu().numpy()

    def _critic_input(self, obs: np.ndarray, act: np.ndarray) -> torch.Tensor:
        o = self._tensor("obs", obs, self.obs_dim)
        a = self._tensor("act", act, self.act_dim, rows=o.shape[0])
        return torch.cat([self._norm_obs(o), self._norm_act(a)], dim=1)

    def risk(self, obs: np.ndarray, act: np.ndarray) -> np.ndarray:
        """obs (N, D), act (N, A) -> (N,) float64 max(Q1, Q2)(s, a) of the safety critic:
        the discounted probability of a constraint violation, in [0, 1]."""
        with torch.inference_mode():
            q = self.critics.value(self._critic_input(obs, act), "safety")
            return q.double().cpu().numpy()

    def goal_risk(self, obs: np.ndarray, act: np.ndarray) -> np.ndarray:
        """obs (N, D), act (N, A) -> (N,) float64 1 - min(Q1, Q2)(s, a) of the goal critic."""
        if not self.has_goal_critic:
            raise RuntimeError("goal_risk needs Learner(..., goal_critic=True)")
        with torch.inference_mode():
            q = self.critics.value(self._critic_input(obs, act), "goal")
            return (1.0 - q).double().cpu().numpy()

    # -------------------------------------------------------------------------- data
    @property
    def human_data_size(self) -> int:
        return len(self.human)

    def add_human_data(self, obs: np.ndarray, act: np.ndarray) -> None:
        """Append k expert labels: obs (k, D), act (k, A) (each member gets its bootstrap
        multiplicity of every sample)."""
        o = self._tensor("obs", obs, self.obs_dim)
        a = self._tensor("act", act, self.act_dim, rows=o.shape[0])
        self.human.add(o, a)
        self.fleet_samples += int(o.shape[0])

    def add_transitions(self, obs: np.ndarray, act: np.ndarray, violation: np.ndarray,
                        next_obs: np.ndarray, done: np.ndarray,
                        success: np.ndarray | None = None) -> None:
        """Append k critic transitions: obs, next_obs (k, D); act (k, A); violation, done,
        success (k,) bool or {0, 1} (success defaults to all 0). See the module docstring
        for what each flag means."""
        o = self._tensor("obs", obs, self.obs_dim)
        k = o.shape[0]
        a = self._tensor("act", act, self.act_dim, rows=k)
        o2 = self._tensor("next_obs", next_obs, self.obs_dim, rows=k)
        flags = [self._flag(name, x, k) for name, x in
                 (("violation", violation), ("done", done),
                  ("success", np.zeros(k) if success is None else success))]
        self.replay.add(o, a, flags[0], o2, flags[1], flags[2])

    def _flag(self, name: str, x: object, rows: int) -> torch.Tensor:
        t = self._tensor(name, np.asarray(x, dtype=np.float32).reshape(-1), None, rows=rows)
        if bool(((t != 0) & (t != 1)).any()):
            raise ValueError(f"{name} must hold only 0/1 (or bools)")
        return t

    # ----------------------------------------------------------------------- training
    def _actor_step(self, dataset: BootstrapDataset) -> torch.Tensor:
        obs, act = dataset.sample(self.config.batch)  # (E, B, D), (E, B, A)
        pred = self._member_actions_n(self._norm_obs(obs))
        target = self._norm_act(act).clamp_(-1.0, 1.0)  # tanh cannot leave [-1, 1]
        # Sum over members of each member's own MSE: the gradients stay per member.
        loss = (pred - target).square().mean(dim=(1, 2)).sum()
        self.actor_optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.actor_optimizer.step()
        return loss.detach()

    def _critic_batch(self, goal: bool) -> dict[str, torch.Tensor]:
        cfg = self.config
        if goal:
            return self.replay.sample(cfg.batch, "success", cfg.success_fraction, self._gen)
        return self.replay.sample(cfg.batch, "violation", cfg.violating_fraction, self._gen)

    def _critic_targets(self, b: dict[str, torch.Tensor], next_act_n: torch.Tensor,
                        goal: bool) -> tuple[torch.Tensor, ...]:
        """(x, signal, next_x, bootstrap mask) of one critic's batch b, with pi(s') (B, A)
        already in [-1, 1] units."""
        x = torch.cat([self._norm_obs(b["obs"]), self._norm_act(b["act"])], dim=1)
        next_x = torch.cat([self._norm_obs(b["next_obs"]), next_act_n], dim=1)
        mask = 1.0 - b["done"]
        if self.config.violation_terminal or goal:
            mask = mask * (1.0 - b["violation"])
        if goal:
            return x, b["success"], next_x, mask * (1.0 - b["success"])
        return x, b["violation"], next_x, mask

    def policy_step(self) -> None:
        """One BC gradient step of every member on its bootstrap of the human dataset."""
        self._actor_step(self.human)

    def critics_step(self) -> None:
        """One step of the safety critic (and of the goal critic, in the same batched
        step), each on its own batch; pi(s') of all batches in one ensemble forward, the
        current ensemble mean (no target actor)."""
        goals = [False, True] if self.has_goal_critic else [False]
        batches = [self._critic_batch(goal) for goal in goals]
        n = self.config.batch
        with torch.no_grad():
            next_obs = torch.cat([b["next_obs"] for b in batches], dim=0)
            next_act = self._policy_mean_n(self._norm_obs(next_obs))
        parts = [self._critic_targets(b, next_act[i * n:(i + 1) * n], goal)
                 for i, (b, goal) in enumerate(zip(batches, goals, strict=True))]
        x, signal, next_x, mask = (torch.stack(column) for column in zip(*parts, strict=True))
        self.critics.step(x, signal, next_x, mask)

    def pretrain(self, obs: np.ndarray, act: np.ndarray, steps: int | None = None) -> float:
        """Behaviour cloning on expert pairs obs (k, D), act (k, A): `steps` (default
        config.pretrain_steps) gradient steps per member, each member on its bootstrap of
        the pairs. Fits the observation normaliser first. Returns the last mean member MSE
        (in half-range units)."""
        o = self._tensor("obs", obs, self.obs_dim)
        a = self._tensor("act", act, self.act_dim, rows=o.shape[0])
        if o.shape[0] == 0:
            raise ValueError("pretrain needs at least one (obs, act) pair")
        if not self.normalizer_fitted and o.shape[0] >= 2:
            self.fit_normalizer(obs)
        if self.config.pretrain_data_in_dataset:
            dataset = self.human
        else:
            dataset = BootstrapDataset(self.config.members, self.obs_dim, self.act_dim,
                                       self.config.bootstrap, self._gen, self.device,
                                       o.shape[0])
        dataset.add(o, a)
        n = self.config.pretrain_steps if steps is None else int(steps)
        loss = torch.zeros(())
        for _ in range(n):
            loss = self._actor_step(dataset)
        return float(loss) / self.config.members

    def pretrain_critic(self, obs: np.ndarray, act: np.ndarray, violation: np.ndarray,
                        next_obs: np.ndarray, done: np.ndarray,
                        success: np.ndarray | None = None, steps: int | None = None) -> None:
        """Add noisy-expert transitions (as `add_transitions`) to the critic replay, then run
        `steps` (default config.critic_pretrain_steps) critic steps (the goal critic too when
        it exists), the targets tracking at `critic_pretrain_polyak` when set. Call after
        `pretrain` so that pi(s') in the targets is the BC policy."""
        if not self.normalizer_fitted and np.asarray(obs).shape[0] >= 2:
            self.fit_normalizer(obs)
        self.add_transitions(obs, act, violation, next_obs, done, success)
        n = self.config.critic_pretrain_steps if steps is None else int(steps)
        polyak = self.critics.polyak
        if self.config.critic_pretrain_polyak is not None:
            self.critics.polyak = self.config.critic_pretrain_polyak
        try:
            for _ in range(n):
                self.critics_step()
        finally:
            self.critics.polyak = polyak

    def update(self) -> bool:
        """One fleet step of learning: once the fleet's humans have given more than `batch`
        samples (SPEC section 5; the pretraining pairs do not count, so a fleet without
        humans never trains), `iters_per_step` iterations of (one BC step per member, one safety-critic
        step, one goal-critic step); critic steps need >= `batch` stored transitions.
        Returns whether the policy trained."""
        cfg = self.config
        if self.fleet_samples <= cfg.batch:
            return False
        critics_ready = len(self.replay) >= cfg.batch
        for _ in range(cfg.iters_per_step):
            self.policy_step()
            if critics_ready:
                self.critics_step()
        self.updates_done += cfg.iters_per_step
        return True

    # -------------------------------------------------------------------- checkpoints
    def config_dict(self) -> dict:
        """The LearnerConfig as plain values, with the precision "auto" resolved to on this
        machine as `precision_resolved` (for summaries and logs)."""
        return {**self.config.model_dump(), "precision_resolved": self.precision}

    def state_dict(self) -> dict:
        """Everything needed to continue bit-identically: networks, optimizers, normaliser,
        human dataset, critic replay and generator states (tensors and plain values only,
        loadable with torch.load(weights_only=True))."""
        return {
            "dims": {"obs_dim": self.obs_dim, "act_dim": self.act_dim,
                     "goal_critic": self.has_goal_critic},
            "config": self.config.model_dump(),
            "actor": self.actor.state_dict(),
            "actor_optimizer": self.actor_optimizer.state_dict(),
            "critics": self.critics.state_dict(),
            "normalizer": {"mean": self._obs_mean.clone(), "inv_std": self._obs_inv_std.clone(),
                           "fitted": self.normalizer_fitted},
            "human": self.human.state_dict(),
            "replay": self.replay.state_dict(),
            "generators": {"init": self._init_gen.get_state(), "sample": self._gen.get_state()},
            "updates_done": self.updates_done,
            "fleet_samples": self.fleet_samples,
        }

    def load_state_dict(self, state: dict) -> None:
        dims = state["dims"]
        mine = {"obs_dim": self.obs_dim, "act_dim": self.act_dim,
                "goal_critic": self.has_goal_critic}
        if dims != mine:
            raise ValueError(f"checkpoint dims {dims} do not match this learner's {mine}")
        if state["config"] != self.config.model_dump():
            raise ValueError("checkpoint config differs from this learner's config: "
                             f"{state['config']} vs {self.config.model_dump()}")
        self.actor.load_state_dict(state["actor"])
        self.actor_optimizer.load_state_dict(state["actor_optimizer"])
        self.critics.load_state_dict(state["critics"])
        norm = state["normalizer"]
        self._obs_mean = norm["mean"].to(self.device)
        self._obs_inv_std = norm["inv_std"].to(self.device)
        self.normalizer_fitted = bool(norm["fitted"])
        self.human.load_state_dict(state["human"])
        self.replay.load_state_dict(state["replay"])
        # Generator states are CPU byte tensors whatever the device (map_location moves them).
        self._init_gen.set_state(state["generators"]["init"].cpu())
        self._gen.set_state(state["generators"]["sample"].cpu())
        self.updates_done = int(state["updates_done"])
        self.fleet_samples = int(state.get("fleet_samples", 0))

    def save(self, path: str | os.PathLike) -> None:
        """Write state_dict() to `path` atomically (temporary file in the same folder, then
        os.replace)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as f:
                torch.save(self.state_dict(), f)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    def load(self, path: str | os.PathLike) -> None:
        """Load a file written by `save` (torch.load with weights_only=True)."""
        self.load_state_dict(torch.load(path, map_location=self.device, weights_only=True))
