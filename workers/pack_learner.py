"""K jobs' learners in one: every member and critic of a pack trained by one batched step.

`PackedLearner` is the fleet engine's learner (rules.md#learner; what the networks compute is
in `workers.learner`'s docstring, which is also the one-job view of this class). It holds K
jobs' learners of one task side by side, and each job keeps exactly what it would have
alone (K = 1): its networks (drawn from its own init generator,
in the same order), its random stream, its normaliser, its human dataset with its
bootstrap lists, its critic replay. What is shared is the arithmetic:

- the K x E actor members of all jobs run as one stacked `torch.baddbmm` per layer
  (weights concatenated along the member axis), forward and backward; the same for the
  K x 2C twin-Q networks of all jobs' critics (C = 1, or 2 for Fleet-ThriftyDAgger);
- one Adam over all jobs' stacked tensors with per-job step counts, one Polyak update
  (`workers.stacked_banks.StackedAdam`: whole-tensor operations whatever K is);
- `act`, `risk`, `goal_risk` of all K x N robots in one forward each, and the fleet step's
  `act_and_signals` all of them (and the expert's labels) in one planned forward, one CUDA
  graph on CUDA;
- the human datasets live in one (K, rows, D) store with one (K x E, slots) index of the
  bootstrap lists, the replays in (K, rows, width) rings (`workers.pack_stores`): adding
  and sampling is a handful of batched gathers and scatters whatever K is;
- the random draws of all jobs (bootstrap multiplicities, minibatch rows) in one call per
  store: each job's numbers are a counter-based function of its own key and of how many it
  drew before (`workers.job_streams`), so each job draws exactly the numbers it would
  draw alone, and the same numbers on the CPU and on CUDA.

Each job's parameters are its rows of the stacked tensors; a job that is not training yet
(the learner gate, rules.md#learner-gate: more than `batch` fleet samples) is left out of
the step: the forward gathers the rows of the jobs that train, and Adam and the Polyak
update touch only those rows.

Exactness: on the CPU a pack computes, job by job, the same numbers as each job in a pack of
its own (tests/test_pack.py checks K > 1 against K = 1 on every output); elsewhere (CUDA)
up to floating-point reassociation in the batched kernels. The stores' statistics (bootstrap
multiplicities, event oversampling, the newest rows kept) are checked in
tests/test_pack_stores.py.

Jobs of a pack must share the learner's shapes and optimiser settings (`pack_key`); the
discounts and the event fractions may differ per job.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np
import torch

from workers.critics import CriticHead, TwinQCritics
from workers.device_arrays import HostInputs, ranges, to_device
from workers.ensemble import BatchedMLP
from workers.job_streams import JobStreams, PlannedDraws
from workers.learner_config import (
    LearnerConfig,
    precision_name,
    resolve_precision,
    set_matmul_precision,
)
from workers.learner_sizing import shares_observations
from workers.pack_stores import PackedBootstrap, PackedReplay, PackedRings, _grown
from workers.stacked_banks import StackedAdam, StackedMembers, mean_var, per_member
from workers.update_graph import PlannedRuns


class StepForward(NamedTuple):
    """What `PackedLearner.act_and_signals` gives at the fleet's obs (K*N robots, job-major;
    host arrays)."""

    actions: np.ndarray  # (K*N, A) float32, the robot policies' actions
    uncertainty: np.ndarray  # (K*N,) float64, each robot's ensemble variance / max
    risk: np.ndarray  # (K*N,) float64, the safety critics' risk
    goal_risk: dict[int, np.ndarray]  # {job with a goal critic: (N,) float64 goal risk}
    labels: np.ndarray | None  # (K*N, A) float32, `label`'s actions at every robot


# Learner settings a pack's jobs may differ in (everything else must be equal).
PER_JOB_FIELDS: tuple[str, ...] = ("gamma_risk", "gamma_goal", "violating_fraction",
                                   "success_fraction")


def pack_key(config: LearnerConfig) -> str:
    """The learner settings jobs must share to run in one pack, as a canonical string."""
    import json

    values = {k: v for k, v in config.model_dump().items() if k not in PER_JOB_FIELDS}
    return json.dumps(values, sort_keys=True)


class PackedLearner:
    """The learners of K jobs of one task (obs_dim D, act_dim A, bounds (A,)).

    configs[j], seeds[j], goal_critics[j]: what job j's own `Learner` would be given.
    Per-job calls take and return arrays over all K x N robots, job-major: rows
    j * N .. (j + 1) * N - 1 are job j's. `max_transitions`: the most critic transitions a
    job will add (N x T plus the pretraining ones); the rings are cut to it when it is below
    their capacity, which changes nothing (a ring that never wraps holds the same rows).
    `cuda_graphs`: on CUDA, `update` and `act_and_signals` each replay their plan as one
    CUDA graph (`workers.update_graph`; False: launched kernel by kernel, as on the CPU). `robots`:
    each job's robots (N), for `add_transitions(..., robots=...)`.
    """

    def __init__(self, obs_dim: int, act_dim: int, act_low: np.ndarray, act_high: np.ndarray,
                 configs: Sequence[LearnerConfig], seeds: Sequence[int],
                 goal_critics: Sequence[bool], device: str | torch.device = "cpu",
                 max_transitions: int | None = None, cuda_graphs: bool = True,
                 robots: int = 0) -> None:
        k = len(configs)
        if k < 1 or len(seeds) != k or len(goal_critics) != k:
            raise ValueError("PackedLearner needs one config, seed and goal flag per job")
        keys = {pack_key(c) for c in configs}
        if len(keys) != 1:
            raise ValueError("jobs of a pack must share the learner settings other than "
                             f"{', '.join(PER_JOB_FIELDS)}")
        self.jobs = k
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        self.configs = list(configs)
        # Each job's event fractions, for the critics' batches (whole-array lookups).
        self._violating_fraction = np.asarray([c.violating_fraction for c in self.configs])
        self._success_fraction = np.asarray([c.success_fraction for c in self.configs])
        cfg = self.config = configs[0]
        self.device = dev = torch.device(device)
        low = np.asarray(act_low, dtype=np.float64).reshape(-1)
        high = np.asarray(act_high, dtype=np.float64).reshape(-1)
        half = (high - low) / 2
        self.max_var = float(np.mean(half**2))
        self._act_low = torch.as_tensor(low.astype(np.float32), device=dev)
        self._act_high = torch.as_tensor(high.astype(np.float32), device=dev)
        self._centre = torch.as_tensor((high + low) / 2, dtype=torch.float32, device=dev)
        self._half = torch.as_tensor(half, dtype=torch.float32, device=dev)
        self.polyak = cfg.polyak  # the targets' rate; pretrain_critic may set another
        # float32, tf32 or bfloat16; tf32 (and float32's IEEE matmuls) are a switch of the
        # process's CUDA matmuls, set here: the last learner built in a process sets it.
        self.precision = precision_name(cfg.precision, dev)
        self.dtype = resolve_precision(cfg.precision, dev)
        set_matmul_precision(self.precision, dev)
        self.goal = [bool(g) for g in goal_critics]
        # The jobs with a goal critic (fixed for the pack's life), on the host and the device.
        self._goal_jobs = np.flatnonzero(np.asarray(self.goal, dtype=bool))
        self._goal_jobs_t = to_device(self._goal_jobs, dev)
        # Elementwise functions job block by job block, so that a packed job's bits equal the
        # job alone (`_job_blocks`); off on CUDA, and `bench learner --cuda-path` turns it off
        # on the CPU to count and time the CUDA path's operators.
        self.split_per_job = dev.type == "cpu"

        # Job by job, in a fixed order, from each job's own seed: its init generator (on the
        # CPU, so weights do not depend on the device), actor and critics; its sampling
        # stream is keyed by the same seed (`JobStreams`).
        self.streams = JobStreams(seeds, dev)
        self.actors: list[BatchedMLP] = []
        self.critics: list[TwinQCritics] = []  # (only to draw the initial weights)
        critic_in = self.obs_dim + self.act_dim
        for config, seed, goal in zip(configs, seeds, self.goal, strict=True):
            init_seed = np.random.SeedSequence(int(seed)).generate_state(1)[0]
            init_gen = torch.Generator().manual_seed(int(init_seed))
            self.actors.append(BatchedMLP(cfg.members, [self.obs_dim, cfg.hidden, cfg.hidden,
                                                        self.act_dim], init_gen,
                                          self.dtype).to(dev))
            heads = [CriticHead("safety", config.gamma_risk, "max")]
            if goal:
                heads.append(CriticHead("goal", config.gamma_goal, "min"))
            self.critics.append(TwinQCritics(heads, critic_in, cfg.critic_hidden,
                                             cfg.critic_lr, cfg.polyak, init_gen, dev,
                                             self.dtype, cfg.fused_adam))
        # One stacked set of tensors per network kind; the per-job modules only drew them.
        self.actor = StackedMembers(self.actors, self.dtype)
        self.online = StackedMembers([c.online for c in self.critics], self.dtype)
        self.target = StackedMembers([c.target for c in self.critics], self.dtype)
        self.target.copy_(self.online)
        self.target.flat.requires_grad_(False)
        self.gamma = torch.cat([c._gamma for c in self.critics])  # (heads, 1)
        self.use_max = torch.cat([c._use_max for c in self.critics])
        self.head_offsets = np.concatenate([[0], np.cumsum([len(c) for c in self.critics])])
        del self.actors, self.critics
        self.actor_adam = StackedAdam(self.actor, cfg.lr)
        self.critic_adam = StackedAdam(self.online, cfg.critic_lr)
        self.human = PackedBootstrap(k, cfg.members, self.obs_dim, self.act_dim,
                                     cfg.bootstrap, self.streams, dev, cfg.human_capacity)
        rows = cfg.replay_capacity, cfg.event_capacity
        if max_transitions is not None:
            rows = tuple(min(r, max(int(max_transitions), 1)) for r in rows)
        # A ring that holds (nearly) the whole run keeps its observations append-only, and
        # its robots' consecutive transitions share them (`TransitionStore`).
        holds_run = max_transitions is not None and shares_observations(max_transitions,
                                                                        rows[0])
        self.replay = PackedReplay(k, self.obs_dim, self.act_dim, rows[0], rows[1], dev,
                                   grows=holds_run, robots=robots)
        self._obs_mean = torch.zeros(k, 1, self.obs_dim, device=dev)
        self._obs_inv_std = torch.ones(k, 1, self.obs_dim, device=dev)
        self.normalizer_fitted = np.zeros(k, dtype=bool)
        self.fleet_samples = np.zeros(k, dtype=np.int64)
        self.updates_done = np.zeros(k, dtype=np.int64)
        self.active = np.ones(k, dtype=bool)  # False: the job failed, leave it out
        # The plans of update() and act_and_signals(), each replayed as a CUDA graph on CUDA
        # unless cuda_graphs is False.
        self._updates = PlannedRuns(dev, cuda_graphs)
        self._forwards = PlannedRuns(dev, cuda_graphs)
        self._forward_obs: np.ndarray | None = None  # act_and_signals' obs, for its plan

    # ------------------------------------------------------------------ helpers
    def _job_blocks(self, fn, x: torch.Tensor, rows: int | Sequence[int]) -> torch.Tensor:
        """The elementwise `fn` of x, whose leading dimension holds the jobs' blocks (`rows`
        rows each, or rows[i] for the i-th job): block by block when `split_per_job` (the
        CPU's default: a CPU kernel's result for an element can depend on where it falls in
        the tensor, vectorised body or scalar tail, measured: 1 float32 ulp of a sigmoid,
        and each job's own learner applies `fn` to its block alone), else in one call (CUDA:
        every element takes the same code there)."""
        if not self.split_per_job:
            return fn(x)
        parts = x.split(rows if isinstance(rows, int) else list(rows))
        return fn(x) if len(parts) == 1 else torch.cat([fn(part) for part in parts])

    def _to_device(self, x: np.ndarray) -> torch.Tensor:
        return to_device(np.asarray(x, dtype=np.float32), self.device)

    def _norm_obs(self, obs: torch.Tensor, jobs: torch.Tensor | slice = slice(None)
                  ) -> torch.Tensor:
        """Each job's normalised obs (J, ..., D) (rows of `jobs`), clipped to +-obs_clip."""
        mean, inv_std = self._obs_mean[jobs], self._obs_inv_std[jobs]
        shape = (mean.shape[0],) + (1,) * (obs.dim() - 2) + (self.obs_dim,)
        clip = self.config.obs_clip
        return ((obs - mean.view(shape)) * inv_std.view(shape)).clamp_(-clip, clip)

    def _norm_act(self, act: torch.Tensor) -> torch.Tensor:
        return (act - self._centre) / self._half

    def fit_normalizer(self, obs: np.ndarray, jobs: Sequence[int]) -> None:
        """`Learner.fit_normalizer` on obs (k, D) for each of `jobs` not fitted yet."""
        if not self.config.normalize_obs:
            return
        o64 = self._to_device(obs).double()
        if o64.shape[0] < 2:
            raise ValueError(f"fit_normalizer needs >= 2 observations, got {o64.shape[0]}")
        mean = o64.mean(dim=0).float()
        inv_std = (1.0 / o64.std(dim=0, unbiased=False).clamp(min=self.config.std_floor)
                   ).float()
        for j in jobs:
            if not self.normalizer_fitted[j]:
                self._obs_mean[j, 0] = mean
                self._obs_inv_std[j, 0] = inv_std
                self.normalizer_fitted[j] = True

    # ---------------------------------------------------------------- the policy
    def _member_actions_n(self, rows: torch.Tensor | None, n_jobs: int, obs_n: torch.Tensor
                          ) -> torch.Tensor:
        """(J, E, B, A) members' actions in [-1, 1] units at obs_n (J, B, D) of the J jobs
        whose actor rows are `rows` (`StackedMembers.rows`)."""
        e = self.config.members
        out = self.actor.forward(per_member(obs_n, e), rows)
        return self._job_blocks(torch.tanh, out, e).view(n_jobs, e, obs_n.shape[1],
                                                         self.act_dim)

    def _forward_rows(self) -> tuple[torch.Tensor | None, ...]:
        """The member rows a forward over every job reads (`StackedMembers.rows`: made on
        the host once, then looked up): the actors', the safety critics', the goal
        critics' (None where there are none)."""
        k = range(self.jobs)
        goal = (self.online.rows(self._goal_jobs, slice(2, 4)) if self._goal_jobs.size
                else None)
        return self.actor.rows(k), self.online.rows(k, slice(0, 2)), goal

    def _policy_on_device(self, o: torch.Tensor, rows: tuple | None = None
                          ) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalised obs o (K, N, D) -> (actions (K, N, A), uncertainty (K, N)), on the
        device, each job as `Learner.act`; `rows`: `_forward_rows()`, made before."""
        rows = self._forward_rows() if rows is None else rows
        mean_n, var_n = mean_var(self._member_actions_n(rows[0], self.jobs, o))
        actions = torch.clamp(self._centre + self._half * mean_n, self._act_low,
                              self._act_high)
        uncertainty = (var_n * self._half.square()).mean(dim=2) / self.max_var
        return actions, uncertainty

    def _signals_on_device(self, o: torch.Tensor, actions: torch.Tensor,
                           rows: tuple | None = None
                           ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Normalised obs o (K, N, D) and actions (K, N, A) -> (risk (K*N,), goal risk
        (G, N) of the G jobs with a goal critic, or None), on the device; `rows`:
        `_forward_rows()`, made before."""
        k = self.jobs
        _, safety_rows, goal_rows = self._forward_rows() if rows is None else rows
        x = torch.cat([o, self._norm_act(actions)], dim=2)  # (K, N, in)
        q = self._job_blocks(torch.sigmoid,
                             self.online.forward(per_member(x, 2), safety_rows).squeeze(-1),
                             2)
        risk = q.view(k, 2, -1).amax(dim=1).reshape(-1)
        if not self._goal_jobs.size:
            return risk, None
        xg = x[self._goal_jobs_t]
        q = self._job_blocks(torch.sigmoid, self.online.forward(
            per_member(xg, 2), goal_rows).squeeze(-1), 2)
        return risk, 1.0 - q.view(self._goal_jobs.size, 2, -1).amin(dim=1)

    def _norm_obs_of(self, obs: np.ndarray) -> torch.Tensor:
        """Host obs (K*N, D) -> each job's normalised obs (K, N, D) on the device."""
        return self._norm_obs(self._to_device(obs).view(self.jobs, -1, self.obs_dim))

    def act(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray, torch.Tensor]:
        """obs (K*N, D) -> (actions (K*N, A) float32, uncertainty (K*N,) float64, the
        actions as a device tensor (K, N, A) for `signals`), each job as `Learner.act`."""
        with torch.inference_mode():
            actions, uncertainty = self._policy_on_device(self._norm_obs_of(obs))
            return (actions.reshape(-1, self.act_dim).cpu().numpy(),
                    uncertainty.reshape(-1).double().cpu().numpy(), actions)

    def signals(self, obs: np.ndarray, actions: torch.Tensor
                ) -> tuple[np.ndarray, dict[int, np.ndarray]]:
        """Risk (K*N,) of every job (max of its safety twins, `Learner.risk`) and, for the
        jobs with a goal critic, goal risk (N,) (`Learner.goal_risk`), at obs (K*N, D) and
        actions (K, N, A) from `act`."""
        with torch.inference_mode():
            risk, goal = self._signals_on_device(self._norm_obs_of(obs), actions)
            return risk.double().cpu().numpy(), self._goal_dict(
                None if goal is None else goal.double().cpu().numpy())

    def _goal_dict(self, goal: np.ndarray | None) -> dict[int, np.ndarray]:
        return {} if goal is None else dict(zip(self._goal_jobs.tolist(), goal, strict=True))

    def act_and_signals(self, obs: np.ndarray, label: Callable[[torch.Tensor], torch.Tensor]
                        | None = None) -> StepForward:
        """`act` and then `signals` at the same obs (K*N, D), the same numbers, and, where
        `label` is given (the task's expert as a device module: raw obs (M, D) -> actions
        (M, A)), its actions at every robot: a `StepForward`. The obs go to the device in
        one copy and are normalised once, and everything comes back in one copy (on a GPU,
        one wait for the queue a step instead of four). It is planned like `update`: on
        CUDA its run is replayed as one CUDA graph (`workers.update_graph`)."""
        n_all, a = obs.shape[0], self.act_dim
        self._forward_obs = obs
        key = (n_all, id(label), self.actor.flat.data_ptr(),
               self.online.flat.data_ptr(), self._obs_mean.data_ptr(),
               self._obs_inv_std.data_ptr())
        with torch.inference_mode():
            out = self._forwards.run(key, lambda: self._plan_forward(n_all, label))
            host = out.cpu().numpy()
        self._forward_obs = None
        acts = host[:n_all * a].astype(np.float32).reshape(n_all, a)
        rest = host[n_all * a:]
        goal_end = 2 * n_all + self._goal_jobs.size * (n_all // self.jobs)  # (G, N) of them
        goal_host = (rest[2 * n_all:goal_end].reshape(self._goal_jobs.size, -1)
                     if self._goal_jobs.size else None)
        labels = (rest[goal_end:].astype(np.float32).reshape(n_all, a)
                  if label is not None else None)
        return StepForward(acts, rest[:n_all], rest[n_all:2 * n_all],
                           self._goal_dict(goal_host), labels)

    def _plan_forward(self, n_all: int, label) -> tuple[HostInputs, Callable]:
        """The plan of `act_and_signals` at K*N = n_all robots: its one host input is the
        obs (float32, exact in the float64 inputs), its run device work alone whose result
        is one float64 vector (actions, uncertainty, risk, goal risk, labels; float32
        values, exact in float64)."""
        inputs = HostInputs()
        at = inputs.add(n_all * self.obs_dim, lambda: self._forward_obs)
        rows = self._forward_rows()

        def run(values: torch.Tensor) -> torch.Tensor:
            raw = values[at].float().view(self.jobs, -1, self.obs_dim)
            o = self._norm_obs(raw)
            actions, uncertainty = self._policy_on_device(o, rows)
            risk, goal = self._signals_on_device(o, actions, rows)
            parts = [actions.reshape(-1), uncertainty.reshape(-1), risk]
            if goal is not None:
                parts.append(goal.reshape(-1))
            if label is not None:
                parts.append(label(raw.view(n_all, self.obs_dim)).reshape(-1))
            return torch.cat([x.double() for x in parts])

        return inputs, run

    # ---------------------------------------------------------------------- data
    def add_human_data(self, jobs: Sequence[int], counts: Sequence[int], obs: np.ndarray,
                       act: np.ndarray) -> None:
        """Append counts[i] expert labels to job jobs[i] (rows job after job)."""
        self.human.add(jobs, self._to_device(obs), self._to_device(act), counts)
        self.fleet_samples[np.asarray(jobs, dtype=np.int64)] += np.asarray(counts)

    def add_transitions(self, jobs: np.ndarray, counts: np.ndarray, obs: np.ndarray,
                        act: np.ndarray, violation: np.ndarray, next_obs: np.ndarray,
                        done: np.ndarray, success: np.ndarray,
                        robots: np.ndarray | None = None) -> None:
        """Append counts[i] critic transitions to job jobs[i] (rows job after job; the
        flags as in `Learner.add_transitions`). `robots`: each row's robot in its job (at
        most one row a robot), so that a transition continuing its robot's last one shares
        that observation in the replay (the same rows come out either way)."""
        obs = np.asarray(obs, dtype=np.float32)
        next_obs = np.asarray(next_obs, dtype=np.float32)
        self.replay.add(np.asarray(jobs, dtype=np.int64), np.asarray(counts, dtype=np.int64),
                        self._to_device(obs), self._to_device(act),
                        np.asarray(violation, dtype=np.float32), self._to_device(next_obs),
                        np.asarray(done, dtype=np.float32),
                        np.asarray(success, dtype=np.float32), robots,
                        obs if robots is not None else None,
                        next_obs if robots is not None else None)

    # ------------------------------------------------------------------ training
    # A training step is planned, then run. The plan works out on the host what is fixed for
    # its jobs (index layouts, the store rows they read, which networks' rows they train) and
    # registers the host values it reads at every run (dataset and ring sizes, each job's
    # stream counter, the Adam bias corrections) in one `HostInputs`; the run is device work
    # alone on those values. A plan is kept while what it was made for stays the same (its
    # steps' jobs, the stores' addresses, which event rings hold rows, the normaliser's
    # tensors, the critics' polyak: `_run_steps`' key), and on CUDA replayed as one CUDA
    # graph (`workers.update_graph`): the fleet's updates, and the thousands of pretraining
    # steps (BC, then the critics) a job starts with.
    def policy_step(self, jobs: Sequence[int], dataset: PackedBootstrap | None = None,
                    batch: int | None = None) -> torch.Tensor:
        """One BC step of every member of `jobs`, in one batch of `batch` samples per member
        (default config.batch); returns the loss (the sum over the members of each member's
        MSE in half-range units, detached)."""
        batch = self.config.batch if batch is None else int(batch)
        return self._run_steps([("policy", np.asarray(jobs, dtype=np.int64))],
                               dataset or self.human, batch)

    def critics_step(self, jobs: Sequence[int], batch: int | None = None) -> None:
        """One step of every critic of `jobs` (`Learner.critics_step`), in one batch of
        `batch` transitions per critic (default config.batch)."""
        batch = self.config.batch if batch is None else int(batch)
        self._run_steps([("critics", np.asarray(jobs, dtype=np.int64))], self.human, batch)

    def _run_steps(self, steps: Sequence[tuple[str, np.ndarray]], dataset: PackedBootstrap,
                   batch: int) -> torch.Tensor | None:
        """Run `steps` (as `_plan` takes them) once, through the kept plan (and on CUDA its
        graph) where the plan made for them still holds; returns the plan's run's result."""
        critics = {jobs.tobytes(): jobs for kind, jobs in steps if kind == "critics"}
        patterns = tuple(self.replay.event_pattern(*self._critic_pairs(jobs)[1:]).tobytes()
                         for jobs in critics.values())
        # `dataset` is only the policy steps' (the critics read the replay alone)
        key = (tuple((kind, jobs.tobytes()) for kind, jobs in steps), batch, patterns,
               dataset.layout(), self.replay.layout(),
               self._obs_mean.data_ptr(), self._obs_inv_std.data_ptr(), self.polyak)
        return self._updates.run(key, lambda: self._plan(steps, dataset, batch))

    def _plan(self, steps: Sequence[tuple[str, np.ndarray]], dataset: PackedBootstrap,
              batch: int) -> tuple[HostInputs, Callable[[torch.Tensor], torch.Tensor | None]]:
        """Plan `steps`, ("policy", jobs) or ("critics", jobs) in order, with minibatches of
        `batch`, the policy's from `dataset`. Returns the plan's inputs and run(values):
        values = the filled inputs on the device -> the last policy step's loss (None
        without one). Each fill advances the host state the steps advance (stream counters,
        Adam step counts), so a plan runs once per fill."""
        inputs = HostInputs()
        draws = PlannedDraws(self.streams)
        planned = [self._plan_policy_step(jobs, dataset, batch, draws, inputs)
                   if kind == "policy" else self._plan_critics_step(jobs, batch, draws, inputs)
                   for kind, jobs in steps]
        uniforms = draws.plan(inputs)

        def run(values: torch.Tensor) -> torch.Tensor | None:
            u = uniforms(values)
            loss = None
            for step in planned:
                out = step(u, values)
                loss = loss if out is None else out
            return loss

        return inputs, run

    def _plan_policy_step(self, jobs: np.ndarray, dataset: PackedBootstrap, batch: int,
                          draws: PlannedDraws, inputs: HostInputs) -> Callable:
        """One BC step of `jobs` (`policy_step`) as a plan: step(u, values) -> loss."""
        e, d, a = self.config.members, self.obs_dim, self.act_dim
        n_jobs = jobs.size
        gather = dataset.sample_plan(jobs, batch, inputs)
        u_at = draws.take(jobs, e * batch)
        scales_at = inputs.add(2 * n_jobs * e, lambda: self.actor_adam.advance(jobs))
        index = to_device(jobs, self.device)
        rows = self.actor.rows(jobs)

        def step(u: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
            obs, act = gather(u[u_at], values)  # (J, E, B, D), (J, E, B, A)
            o = self._norm_obs(obs, index).view(n_jobs * e, batch, d)
            params = self.actor.params(rows)
            pred = self._job_blocks(torch.tanh, self.actor.forward(o, params=params), e)
            target = self._norm_act(act.view(n_jobs * e, batch, a)).clamp_(-1.0, 1.0)
            loss = (pred - target).square().mean(dim=(1, 2)).sum()
            grad = self.actor.flatten(torch.autograd.grad(loss, params))
            self.actor_adam.apply(rows, grad, values[scales_at].view(2, -1).float())
            return loss.detach()

        return step

    def _critic_pairs(self, jobs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One (job, critic) pair per head of `jobs`, the safety critic then the goal critic
        if any: (heads per job, each pair's job, whether it is a goal pair)."""
        heads_per_job = np.diff(self.head_offsets)[jobs]
        pair_job = np.repeat(jobs, heads_per_job)
        pair_goal = ranges(np.zeros_like(heads_per_job), heads_per_job) == 1
        return heads_per_job, pair_job, pair_goal

    def _plan_critics_step(self, jobs: np.ndarray, batch: int, draws: PlannedDraws,
                           inputs: HostInputs) -> Callable:
        """One step of every critic of `jobs` (`critics_step`: `TwinQCritics.step` over the
        banks of `jobs`, their heads in order) as a plan: step(u, values) -> None."""
        cfg, dev = self.config, self.device
        d, a = self.obs_dim, self.act_dim
        heads_per_job, pair_job, pair_goal = self._critic_pairs(jobs)
        fractions = np.where(pair_goal, self._success_fraction[pair_job],
                             self._violating_fraction[pair_job])
        gather = self.replay.sample_plan(pair_job, pair_goal, fractions, batch, inputs)
        u_at = draws.take(pair_job, batch)
        pair_index = to_device(pair_job, dev)
        # pi(s') of each job on all its batches at once (as the single learner does): jobs
        # with one critic and jobs with two in separate stacked forwards.
        groups = []
        for heads in (1, 2):
            in_group = heads_per_job == heads
            if in_group.any():
                group = jobs[in_group]
                groups.append((self.actor.rows(group), group.size, heads, to_device(
                    np.flatnonzero(np.repeat(in_group, heads_per_job)), dev)))
        goal = to_device(pair_goal, dev)[:, None]
        heads = ranges(self.head_offsets[jobs], heads_per_job)
        if heads.size == len(self.gamma):
            gamma, use_max = self.gamma, self.use_max
        else:
            head_index = to_device(heads, dev)
            gamma, use_max = self.gamma[head_index], self.use_max[head_index]
        rows = self.online.rows(jobs)
        blocks = (2 * heads_per_job).tolist()  # twins per job
        n_rows = int(np.diff(self.online.offsets)[jobs].sum())
        scales_at = inputs.add(2 * n_rows, lambda: self.critic_adam.advance(jobs))
        polyak = self.polyak
        n_pairs = pair_job.size

        def step(u: torch.Tensor, values: torch.Tensor) -> None:
            data = gather(u[u_at], values)  # (P, B, width)
            obs_n = self._norm_obs(data[:, :, :d], pair_index)
            next_obs_n = self._norm_obs(data[:, :, d + a:2 * d + a], pair_index)
            next_act = torch.empty(n_pairs, batch, a, device=dev)
            with torch.no_grad():
                for actor_rows, n_group, n_heads, where in groups:
                    x = next_obs_n[where].view(n_group, n_heads * batch, d)
                    mean_n = mean_var(self._member_actions_n(actor_rows, n_group, x))[0]
                    next_act[where] = mean_n.view(n_group * n_heads, batch, a)
            x = torch.cat([obs_n, self._norm_act(data[:, :, d:d + a])], dim=2)
            next_x = torch.cat([next_obs_n, next_act], dim=2)
            violation, done, success = data[:, :, -3], data[:, :, -2], data[:, :, -1]
            mask = 1.0 - done
            if cfg.violation_terminal:
                mask = mask * (1.0 - violation)
            else:
                mask = torch.where(goal, mask * (1.0 - violation), mask)
            mask = torch.where(goal, mask * (1.0 - success), mask)
            signal = torch.where(goal, success, violation)
            with torch.no_grad():
                next_q = self._job_blocks(torch.sigmoid, self.target.forward(
                    per_member(next_x, 2), rows).squeeze(-1), blocks)
                q2 = next_q.view(n_pairs, 2, -1)
                merged = torch.where(use_max, q2.amax(dim=1), q2.amin(dim=1))
                y = signal + mask * gamma * merged
            params = self.online.params(rows)
            q = self._job_blocks(torch.sigmoid, self.online.forward(
                per_member(x, 2), params=params).squeeze(-1), blocks).view(n_pairs, 2, batch)
            loss = (q - y[:, None, :]).square().mean(dim=2).sum()
            grad = self.online.flatten(torch.autograd.grad(loss, params))
            self.critic_adam.apply(rows, grad, values[scales_at].view(2, -1).float())
            self._polyak_update(rows, polyak)

        return step

    def _polyak_update(self, rows: torch.Tensor | None, polyak: float) -> None:
        """target += polyak x (online - target) on the critic rows `rows` (None: all), in
        plain multiplies and adds (position-independent, as `StackedAdam`)."""
        target, online = self.target.flat, self.online.flat
        with torch.no_grad():
            if rows is None:
                target.add_((online - target).mul_(polyak))
            else:
                t = target.index_select(0, rows)
                t.add_((online.index_select(0, rows) - t).mul_(polyak))
                target.index_copy_(0, rows, t)

    def pretrain(self, obs: np.ndarray, act: np.ndarray, steps: int | None = None) -> float:
        """Behaviour cloning of every job on the same expert pairs obs (k, D), act (k, A):
        `steps` (default config.pretrain_steps) gradient steps per member of
        `pretrain_batch` (default batch) samples, each member on its bootstrap of the pairs,
        after fitting each job's normaliser (k >= 2). Returns
        the last step's mean member MSE (half-range units; 0 without steps)."""
        cfg, k = self.config, self.jobs
        jobs = list(range(k))
        if obs.shape[0] >= 2:
            self.fit_normalizer(obs, jobs)
        if cfg.pretrain_data_in_dataset:
            dataset = self.human
        else:
            dataset = PackedBootstrap(k, cfg.members, self.obs_dim, self.act_dim,
                                      cfg.bootstrap, self.streams, self.device, obs.shape[0])
        n = obs.shape[0]
        dataset.add(jobs, self._to_device(np.tile(obs, (k, 1))),
                    self._to_device(np.tile(act, (k, 1))), [n] * k)
        loss = torch.zeros(())
        for _ in range(cfg.pretrain_steps if steps is None else int(steps)):
            loss = self.policy_step(jobs, dataset, cfg.pretrain_batch)
        return float(loss) / (cfg.members * k)

    def pretrain_critic(self, obs: np.ndarray, act: np.ndarray, violation: np.ndarray,
                        next_obs: np.ndarray, done: np.ndarray,
                        success: np.ndarray | None = None, steps: int | None = None) -> None:
        """`Learner.pretrain_critic` of every job on the same transitions (the targets
        tracking at `critic_pretrain_polyak` when set), batches of `pretrain_batch`
        (default batch) transitions."""
        k = self.jobs
        jobs = list(range(k))
        self.fit_normalizer(obs, jobs)
        n = obs.shape[0]

        def tile(x: np.ndarray) -> np.ndarray:  # the same rows for every job
            x = np.asarray(x)
            return np.tile(x, (k, 1)) if x.ndim == 2 else np.tile(x.reshape(-1), k)

        if success is None:
            success = np.zeros(n)
        self.add_transitions(np.arange(k), np.full(k, n), tile(obs), tile(act),
                             tile(violation), tile(next_obs), tile(done), tile(success))
        polyak = self.polyak
        if self.config.critic_pretrain_polyak is not None:
            self.polyak = self.config.critic_pretrain_polyak
        try:
            for _ in range(self.config.critic_pretrain_steps if steps is None else int(steps)):
                self.critics_step(jobs, self.config.pretrain_batch)
        finally:
            self.polyak = polyak

    def update(self) -> np.ndarray:
        """`Learner.update` of every active job: those past the gate train, in one batch
        (`iters_per_step` policy and critics steps, planned once while the jobs that train,
        the event rings that hold rows and the stores' layout stay the same). Returns (K,)
        bool, which jobs trained."""
        cfg = self.config
        trains = self.active & (self.fleet_samples > cfg.batch)
        jobs = np.flatnonzero(trains)
        if not jobs.size or not cfg.iters_per_step:
            return trains
        critic_jobs = jobs[self.replay.all.size[jobs] >= cfg.batch]
        steps = [("policy", jobs)] + ([("critics", critic_jobs)] if critic_jobs.size else [])
        self._run_steps(steps * cfg.iters_per_step, self.human, cfg.batch)
        self.updates_done[trains] += cfg.iters_per_step
        return trains

    # ------------------------------------------------------------ one job's learner
    def config_dict(self, job: int) -> dict:
        """What `Learner.config_dict` gives for job `job`."""
        failures = [r.capture_failure for r in (self._updates, self._forwards)
                    if r.capture_failure]
        return {**self.configs[job].model_dump(), "precision_resolved": self.precision,
                "cuda_graphs": self._updates.graphs and self._forwards.graphs,
                **({"graph_capture_failures": failures} if failures else {})}

    def replay_rows(self, job: int) -> dict[str, int]:
        """What job `job`'s critic replay holds: transitions, the observations they link to
        (where consecutive transitions share them, about one a transition) and the event
        stores' rows."""
        store = self.replay.all
        return {"transitions": int(store.size[job]),
                "observations": int(store.states.size[job]),
                **{f"{name}_transitions": int(r.size[job])
                   for name, r in self.replay.events.items()}}

    # --------------------------------------------------------------- checkpoints
    def state_dict(self) -> dict:
        """Everything needed to continue bit-identically: the stacked networks, both Adams'
        moments and step counts, normalisers, human store, replay rings and each job's count
        of random numbers drawn (tensors and plain values only: torch.load(weights_only=True))."""
        def adam(opt: StackedAdam) -> dict:
            return {"exp_avg": opt.exp_avg.clone(), "exp_avg_sq": opt.exp_avg_sq.clone(),
                    "steps": opt.steps.tolist()}

        def rings(r: PackedRings) -> dict:  # the rows written so far (the rest is unset)
            return {"data": r.data[:, :int(r.size.max())].clone(), "size": r.size.tolist(),
                    "next": r.next.tolist()}

        h = self.human
        rows, slots = int(h.size.max()), int(h.member_count_host.max()) if h.size.any() else 0
        return {
            "dims": {"obs_dim": self.obs_dim, "act_dim": self.act_dim, "goal_critic": self.goal},
            "configs": [c.model_dump() for c in self.configs],
            "actor": self.actor.flat.detach().clone(),
            "online": self.online.flat.detach().clone(),
            "target": self.target.flat.detach().clone(),
            "actor_adam": adam(self.actor_adam), "critic_adam": adam(self.critic_adam),
            "normalizer": {"mean": self._obs_mean.clone(), "inv_std": self._obs_inv_std.clone(),
                           "fitted": self.normalizer_fitted.tolist()},
            "human": {"obs": h.obs[:, :rows].clone(), "act": h.act[:, :rows].clone(),
                      "size": h.size.tolist(),
                      # a list's slots past its count are unset: saved as 0
                      "member_index": torch.where(
                          torch.arange(slots, device=h.device) < h.member_count[:, None],
                          h.member_index[:, :slots], 0),
                      "member_count": h.member_count.clone()},
            "replay": {name: rings(r) for name, r in self.replay.rings().items()},
            "streams_drawn": self.streams.state(),
            "updates_done": self.updates_done.tolist(),
            "fleet_samples": self.fleet_samples.tolist(),
            "polyak": self.polyak,
        }

    def load_state_dict(self, state: dict) -> None:
        """Continue from `state_dict()` of a pack with the same dims and configs (raises
        ValueError otherwise). The networks and moments are copied into the existing
        tensors, whose per-job views the optimisers hold."""
        mine = {"obs_dim": self.obs_dim, "act_dim": self.act_dim, "goal_critic": self.goal}
        if "streams_drawn" not in state:
            raise ValueError("checkpoint from a learner that drew from torch generators (before "
                             "the counter-based streams): it cannot continue bit-identically; "
                             "rerun the job from its start")
        if state["dims"] != mine:
            raise ValueError(f"checkpoint dims {state['dims']} do not match this learner's "
                             f"{mine}")
        configs = [c.model_dump() for c in self.configs]
        if state["configs"] != configs:
            raise ValueError("checkpoint config differs from this learner's config: "
                             f"{state['configs']} vs {configs}")
        dev = self.device
        with torch.no_grad():
            for name in ("actor", "online", "target"):
                getattr(self, name).flat.copy_(state[name])
            for name in ("actor_adam", "critic_adam"):
                opt, saved = getattr(self, name), state[name]
                opt.exp_avg.copy_(saved["exp_avg"])
                opt.exp_avg_sq.copy_(saved["exp_avg_sq"])
                opt.steps = np.asarray(saved["steps"], dtype=np.int64)
        norm = state["normalizer"]
        self._obs_mean, self._obs_inv_std = norm["mean"].to(dev), norm["inv_std"].to(dev)
        self.normalizer_fitted = np.asarray(norm["fitted"], dtype=bool)
        h, saved = self.human, state["human"]
        rows, slots = saved["obs"].shape[1], saved["member_index"].shape[1]
        h.obs, h.act = _grown(h.obs, rows, 1), _grown(h.act, rows, 1)
        h.obs[:, :rows], h.act[:, :rows] = saved["obs"].to(dev), saved["act"].to(dev)
        h.size = np.asarray(saved["size"], dtype=np.int64)
        h.member_index = _grown(h.member_index, slots, 1)
        h.member_index[:, :slots] = saved["member_index"].to(dev)
        h.set_member_count(saved["member_count"])
        mine = self.replay.rings()
        if set(state["replay"]) != set(mine):
            raise ValueError("checkpoint's replay holds other stores than this learner's "
                             f"({sorted(state['replay'])} against {sorted(mine)}; before "
                             "the observation store the rows were whole): rerun the job "
                             "from its start")
        for name, r in mine.items():
            data = state["replay"][name]["data"]
            if data.shape[1] > r.capacity:
                r.grow(data.shape[1])
            r.data[:, :data.shape[1]] = data.to(dev)
            r.size = np.asarray(state["replay"][name]["size"], dtype=np.int64)
            r.next = np.asarray(state["replay"][name]["next"], dtype=np.int64)
        self.replay.all.forget_robots()
        self.streams.load(state["streams_drawn"])
        self.updates_done = np.asarray(state["updates_done"], dtype=np.int64)
        self.fleet_samples = np.asarray(state["fleet_samples"], dtype=np.int64)
        self.polyak = float(state["polyak"])
