"""The learner (rules.md#learner): the robot policy pi_R and the allocation signals.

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
`violation_terminal=False` to bootstrap through violations as the literal formula of
rules.md#safety-critic does.

Observation normalisation is on by default. The networks compute in float32 by default, so
that every x86 CPU gives the same digits; `precision="bfloat16"` computes the hidden layers
in bfloat16 (about 2x faster on CPUs with AMX, digits that depend on the CPU), "tf32" (CUDA
only) keeps float32 tensors with TF32 tensor-core matmuls, and "auto" is the device's
default: tf32 on CUDA, float32 on the CPU; what those choices were measured to give is in
docs/benchmarks.md ("Learner", "Reproducibility").

Everything random comes from `seed`: the initial weights from a torch.Generator on the CPU
(so that weights do not depend on the device), the sampling from a counter-based stream
(`workers.job_streams`: the same numbers on any device). The same seed and the same calls
give bit-identical results on the CPU at a fixed thread count (and on CUDA, as far as
tested).

`Learner` is one job's view of the fleet engine's learner, `workers.pack_learner.PackedLearner`
with K = 1 (the arithmetic lives there once), for the users that hold one learner: the
expert evaluation, the BC study, `fleetpipe bench learner` and the tests. It checks its
inputs and takes and returns one job's arrays.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import torch

from workers.learner_config import TASK_LEARNER_DEFAULTS, LearnerConfig, resolve_precision
from workers.pack_learner import PackedLearner
from workers.stacked_banks import StackedMembers

__all__ = ["TASK_LEARNER_DEFAULTS", "Learner", "LearnerConfig", "resolve_precision"]


class MembersView:
    """One job's members of a one-job `StackedMembers` (its tensors are the job's), called
    like `workers.ensemble.BatchedMLP`: x (B, in) or (E, B, in) -> (E, B, out)."""

    def __init__(self, bank: StackedMembers) -> None:
        self.bank = bank
        self.members, self.n_layers = int(bank.offsets[-1]), bank.n_layers

    @property
    def weights(self) -> list[torch.Tensor]:
        return self.bank.weights

    @property
    def biases(self) -> list[torch.Tensor]:
        return self.bank.biases

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() == 2:
            x = x.unsqueeze(0).expand(self.members, *x.shape)
        return self.bank.forward(x)

    def parameters(self) -> list[torch.Tensor]:
        """The weights and biases (`BatchedMLP.parameters()` order), views of the bank."""
        return self.bank.weights + self.bank.biases


class CriticsView:
    """One job's critics: `online` and `target` twin-Q members (safety twins first, then the
    goal twins) and the targets' Polyak rate."""

    def __init__(self, pack: PackedLearner) -> None:
        self.pack = pack
        self.online, self.target = MembersView(pack.online), MembersView(pack.target)

    @property
    def polyak(self) -> float:
        return self.pack.polyak

    @polyak.setter
    def polyak(self, value: float) -> None:
        self.pack.polyak = float(value)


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
        self.has_goal_critic = bool(goal_critic)
        self.pack = PackedLearner(self.obs_dim, self.act_dim, low, high, [self.config],
                                  [self.seed], [self.has_goal_critic], device=self.device)
        self.precision, self.max_var = self.pack.precision, self.pack.max_var
        self.actor = MembersView(self.pack.actor)
        self.critics = CriticsView(self.pack)

    # ----------------------------------------------------------------- input checking
    def _array(self, name: str, x: object, width: int | None, rows: int | None = None
               ) -> np.ndarray:
        """x as a (k, width) float32 array (or (k,) when width is None), checked."""
        arr = np.asarray(x, dtype=np.float32)
        expected = "(k,)" if width is None else f"(k, {width})"
        if (width is None and arr.ndim != 1) or (width is not None and
                                                 (arr.ndim != 2 or arr.shape[1] != width)):
            raise ValueError(f"{name} must have shape {expected}, got {arr.shape}")
        if rows is not None and arr.shape[0] != rows:
            raise ValueError(f"{name} has {arr.shape[0]} rows, expected {rows} (as obs)")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} contains NaN or inf")
        return arr

    def _pair(self, obs: object, act: object) -> tuple[np.ndarray, np.ndarray]:
        o = self._array("obs", obs, self.obs_dim)
        return o, self._array("act", act, self.act_dim, rows=o.shape[0])

    def _transitions(self, obs, act, violation, next_obs, done, success
                     ) -> tuple[np.ndarray, ...]:
        """Checked (obs, act, violation, next_obs, done, success) of k transitions (success
        None: all 0)."""
        o, a = self._pair(obs, act)
        k = o.shape[0]
        o2 = self._array("next_obs", next_obs, self.obs_dim, rows=k)
        flags = [self._flag(name, x, k) for name, x in
                 (("violation", violation), ("done", done),
                  ("success", np.zeros(k) if success is None else success))]
        return o, a, flags[0], o2, flags[1], flags[2]

    def _flag(self, name: str, x: object, rows: int) -> np.ndarray:
        f = self._array(name, np.asarray(x, dtype=np.float32).reshape(-1), None, rows=rows)
        if bool(((f != 0) & (f != 1)).any()):
            raise ValueError(f"{name} must hold only 0/1 (or bools)")
        return f

    # ------------------------------------------------------------------ normalisation
    @property
    def normalizer_fitted(self) -> bool:
        return bool(self.pack.normalizer_fitted[0])

    @property
    def _obs_mean(self) -> torch.Tensor:
        return self.pack._obs_mean[0, 0]

    @property
    def _obs_inv_std(self) -> torch.Tensor:
        return self.pack._obs_inv_std[0, 0]

    def fit_normalizer(self, obs: np.ndarray) -> None:
        """Fit the observation mean/std on obs (k, D), k >= 2; later calls are ignored."""
        self.pack.fit_normalizer(self._array("obs", obs, self.obs_dim), [0])

    def _norm_obs(self, obs: torch.Tensor) -> torch.Tensor:
        """Normalised obs (B, D) (clipped to +-obs_clip)."""
        return self.pack._norm_obs(obs.unsqueeze(0))[0]

    def _critic_input(self, obs: np.ndarray, act: np.ndarray) -> torch.Tensor:
        """[s_n, a_n] (B, D + A): what the critics read."""
        o, a = self._pair(obs, act)
        return torch.cat([self._norm_obs(torch.from_numpy(o).to(self.device)),
                          self.pack._norm_act(torch.from_numpy(a).to(self.device))], dim=1)

    # ---------------------------------------------------------------------- the policy
    def act(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """obs (N, D) -> (actions (N, A) float32, ensemble mean within [low, high];
        uncertainty (N,) float64 in [0, 1], the mean over action dims of the ensemble
        variance (in action units squared) divided by max_var)."""
        actions, uncertainty, _ = self.pack.act(self._array("obs", obs, self.obs_dim))
        return actions, uncertainty

    def _signals(self, obs: np.ndarray, act: np.ndarray):
        o, a = self._pair(obs, act)
        return self.pack.signals(o, torch.from_numpy(a).to(self.device).view(1, -1,
                                                                             self.act_dim))

    def risk(self, obs: np.ndarray, act: np.ndarray) -> np.ndarray:
        """obs (N, D), act (N, A) -> (N,) float64 max(Q1, Q2)(s, a) of the safety critic:
        the discounted probability of a constraint violation, in [0, 1]."""
        return self._signals(obs, act)[0]

    def goal_risk(self, obs: np.ndarray, act: np.ndarray) -> np.ndarray:
        """obs (N, D), act (N, A) -> (N,) float64 1 - min(Q1, Q2)(s, a) of the goal critic."""
        if not self.has_goal_critic:
            raise RuntimeError("goal_risk needs Learner(..., goal_critic=True)")
        return self._signals(obs, act)[1][0]

    # -------------------------------------------------------------------------- data
    @property
    def human_data_size(self) -> int:
        return int(self.pack.human.size[0])

    @property
    def fleet_samples(self) -> int:
        """Human samples added by add_human_data (not pretraining)."""
        return int(self.pack.fleet_samples[0])

    @property
    def updates_done(self) -> int:
        """update() iterations run so far."""
        return int(self.pack.updates_done[0])

    def add_human_data(self, obs: np.ndarray, act: np.ndarray) -> None:
        """Append k expert labels: obs (k, D), act (k, A) (each member gets its bootstrap
        multiplicity of every sample)."""
        o, a = self._pair(obs, act)
        if len(o):
            self.pack.add_human_data([0], [len(o)], o, a)

    def add_transitions(self, obs: np.ndarray, act: np.ndarray, violation: np.ndarray,
                        next_obs: np.ndarray, done: np.ndarray,
                        success: np.ndarray | None = None) -> None:
        """Append k critic transitions: obs, next_obs (k, D); act (k, A); violation, done,
        success (k,) bool or {0, 1} (success defaults to all 0). See the module docstring
        for what each flag means."""
        rows = self._transitions(obs, act, violation, next_obs, done, success)
        k = rows[0].shape[0]
        if k:
            self.pack.add_transitions(np.zeros(1, np.int64), np.full(1, k), *rows)

    # ----------------------------------------------------------------------- training
    def policy_step(self) -> None:
        """One BC gradient step of every member on its bootstrap of the human dataset."""
        self.pack.policy_step([0])

    def critics_step(self) -> None:
        """One step of the safety critic (and of the goal critic, in the same batched
        step), each on its own batch; pi(s') from the current ensemble mean."""
        self.pack.critics_step([0])

    def pretrain(self, obs: np.ndarray, act: np.ndarray, steps: int | None = None) -> float:
        """Behaviour cloning on expert pairs obs (k, D), act (k, A): `steps` (default
        config.pretrain_steps) gradient steps per member, each member on its bootstrap of
        the pairs. Fits the observation normaliser first. Returns the last mean member MSE
        (in half-range units)."""
        o, a = self._pair(obs, act)
        if o.shape[0] == 0:
            raise ValueError("pretrain needs at least one (obs, act) pair")
        return self.pack.pretrain(o, a, steps)

    def pretrain_critic(self, obs: np.ndarray, act: np.ndarray, violation: np.ndarray,
                        next_obs: np.ndarray, done: np.ndarray,
                        success: np.ndarray | None = None, steps: int | None = None) -> None:
        """Add noisy-expert transitions (as `add_transitions`) to the critic replay, then run
        `steps` (default config.critic_pretrain_steps) critic steps (the goal critic too when
        it exists), the targets tracking at `critic_pretrain_polyak` when set. Call after
        `pretrain` so that pi(s') in the targets is the BC policy."""
        self.pack.pretrain_critic(*self._transitions(obs, act, violation, next_obs, done,
                                                     success), steps=steps)

    def update(self) -> bool:
        """One fleet step of learning: once the fleet's humans have given more than `batch`
        samples (rules.md#learner-gate; the pretraining pairs do not count, so a fleet without
        humans never trains), `iters_per_step` iterations of (one BC step per member, one
        safety-critic step, one goal-critic step); critic steps need >= `batch` stored
        transitions. Returns whether the policy trained."""
        return bool(self.pack.update()[0])

    # -------------------------------------------------------------------- checkpoints
    def config_dict(self) -> dict:
        """The LearnerConfig as plain values, with the precision "auto" resolved to on this
        machine as `precision_resolved` (for summaries and logs)."""
        return self.pack.config_dict(0)

    def state_dict(self) -> dict:
        """Everything needed to continue bit-identically (`PackedLearner.state_dict`)."""
        return self.pack.state_dict()

    def load_state_dict(self, state: dict) -> None:
        self.pack.load_state_dict(state)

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
