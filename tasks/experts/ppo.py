"""PPO for the expert supervisors (CleanRL's continuous PPO, on the batched task env).

Clipped surrogate, GAE(lambda), separate value MLP, optional entropy bonus, running
observation normalisation, state-independent Gaussian log-std, linear learning-rate decay,
and a small training-only penalty on action changes (`action_rate_penalty`), which turned a
bang-bang controller (return ~370, the tray shaking the ball) into a smooth one (~410).
A violation ends an episode as terminal (value 0); a timeout bootstraps from the value of
the last observation. The env never resets by itself (tasks/env.py): the trainer resets
worlds that are done or violating after each step. The actor's mean with the final
normaliser becomes the expert (tasks/experts/policy.py).
"""

from __future__ import annotations

import json
import os
import platform
import time
import types
import typing
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from tasks.atomic import write_atomic, write_text_atomic
from tasks.experts.policy import Expert, mlp, save_expert


@dataclass
class PPOConfig:
    """PPO hyperparameters. The defaults are ball_balance's (tuned on it); other tasks
    override fields in `TASK_PPO`, and `ppo_config(task, ...)` merges both."""

    total_steps: int = 20_000_000  # robot-steps (env steps summed over the worlds)
    n_envs: int = 256  # parallel worlds
    horizon: int = 32  # steps per env per rollout
    epochs: int = 5  # passes over each rollout
    minibatches: int = 4  # per epoch
    lr: float = 3e-4  # Adam: the initial learning rate
    # "linear": lr decays linearly to 0 over total_steps. "adaptive" (rl_games'): after each
    # epoch, lr / 1.5 if the epoch's mean approximate KL exceeds 2 * kl_target, x 1.5 if it
    # is below kl_target / 2, kept in [1e-6, 1e-2].
    lr_schedule: str = "linear"
    kl_target: float = 0.008  # for lr_schedule "adaptive"
    gamma: float = 0.995  # ~2 s horizon: catching a fast ball pays off seconds later
    gae_lambda: float = 0.95
    clip: float = 0.2  # surrogate ratio clip
    vf_coef: float = 0.5  # value loss weight
    ent_coef: float = 0.0  # entropy bonus weight
    max_grad_norm: float = 0.5  # global gradient-norm clip
    reward_scale: float = 0.1  # keeps value targets O(1)
    # Training-only shaping: minus this times the mean squared change of the (clipped)
    # action between steps. Without it PPO settles on a bang-bang controller that shakes
    # the tray and the ball (and loses task reward the policy cannot attribute to noise).
    action_rate_penalty: float = 0.1
    init_log_std: float = -0.5  # initial log std of the Gaussian policy
    hidden: list[int] = field(default_factory=lambda: [64, 64])  # actor MLP (tanh)
    critic_hidden: list[int] = field(default_factory=lambda: [128, 128])  # value MLP
    obs_clip: float = 10.0  # normalised observations are clipped to +-this
    seed: int = 0
    # --- how the run executes, not what it learns (free to change on --resume) ---
    device: str = "cpu"  # torch device of the nets
    # Physics backend of the training worlds: "cpu" (MuJoCo C over physics_threads) or
    # "gpu" (MuJoCo Warp on CUDA, Warp's CPU device without one). A run may switch on
    # --resume: the checkpoint holds the state of the worlds, not of a backend.
    physics: str = "cpu"
    torch_threads: int = 1  # CPU threads of the nets; physics takes the cores
    physics_threads: int | None = None  # MuJoCo threads; None: all cores
    log_every: int = 10  # iterations
    checkpoint_every: int = 50  # iterations
    time_limit_s: float | None = None  # stop after the iteration that passes it (this call)
    stop_after: int | None = None  # stop after this many iterations (this call)


# Fields a resumed run may change: where and how it runs, how long, how often it reports.
RUN_FIELDS = frozenset({"total_steps", "device", "physics", "torch_threads",
                        "physics_threads",
                        "log_every", "checkpoint_every", "time_limit_s",
                        "stop_after"})

# Per-task overrides of PPOConfig's defaults (ball_balance uses the defaults).
TASK_PPO: dict[str, dict[str, Any]] = {
    "ball_balance": {},
    # Isaac Gym's HumanoidPPO (rl_games): gamma 0.99, GAE 0.95, horizon 32, 5 epochs of 4
    # minibatches, clip 0.2, grad norm 1, no entropy, rewards x 0.01, initial sigma 1,
    # KL-adaptive lr from 5e-4 (target 0.008); nets 256-128 instead of 400-200-100 (to
    # train within an hour of 2-core CPU time), tanh instead of ELU (the expert file's MLP).
    "humanoid": {
        "total_steps": 40_000_000, "n_envs": 2048, "horizon": 32, "epochs": 5,
        "minibatches": 4, "lr": 5e-4, "lr_schedule": "adaptive", "kl_target": 0.008,
        "gamma": 0.99, "gae_lambda": 0.95, "clip": 0.2,
        "vf_coef": 0.5, "ent_coef": 0.0, "max_grad_norm": 1.0, "reward_scale": 0.01,
        "action_rate_penalty": 0.0, "init_log_std": 0.0, "hidden": [256, 128],
        "critic_hidden": [256, 128],
    },
    # Isaac Gym's AnymalPPO (rl_games): nets 256-128-64, gamma 0.99, GAE 0.95, horizon 24,
    # 5 epochs, clip 0.2, grad norm 1, no entropy, initial sigma 1, 4096 worlds; 4
    # minibatches of 24576 instead of its 3 of 32768, lr 5e-4 with linear decay instead of
    # its KL-adaptive 3e-4, rewards unscaled (they are <= 0.03 a step, values <= 3).
    # Training-only shaping: the action-rate penalty at legged_gym's weight (0.01 x dt x
    # sum over 12 joints = 0.0024 x the mean over joints).
    "anymal": {
        "total_steps": 30_000_000, "n_envs": 4096, "horizon": 24, "epochs": 5,
        "minibatches": 4, "lr": 5e-4, "gamma": 0.99, "gae_lambda": 0.95, "clip": 0.2,
        "vf_coef": 0.5, "ent_coef": 0.0, "max_grad_norm": 1.0, "reward_scale": 1.0,
        "action_rate_penalty": 0.0024, "init_log_std": 0.0, "hidden": [256, 128, 64],
        "critic_hidden": [256, 128, 64],
    },
    # Isaac Gym's AllegroHandPPO (rl_games): gamma 0.99, GAE 0.95, 5 epochs, clip 0.2,
    # grad norm 1, no entropy, rewards x 0.01, initial sigma 1, KL-adaptive lr from 5e-4
    # (target 0.016), no action-rate term, 16384 worlds x 8 steps in minibatches of 32768;
    # nets 512-256-128 as its but tanh instead of ELU (the expert file's MLP).
    # total_steps: our estimate for the RotateZ goals (Isaac Gym's 655M are for full random
    # orientations); a run stops and goes on with --time-limit / --resume, and --steps on
    # a resume raises it.
    "allegro_hand": {
        "total_steps": 100_000_000, "n_envs": 16384, "horizon": 8, "epochs": 5,
        "minibatches": 4, "lr": 5e-4, "lr_schedule": "adaptive", "kl_target": 0.016,
        "gamma": 0.99, "gae_lambda": 0.95, "clip": 0.2, "vf_coef": 0.5, "ent_coef": 0.0,
        "max_grad_norm": 1.0, "reward_scale": 0.01, "action_rate_penalty": 0.0,
        "init_log_std": 0.0, "hidden": [512, 256, 128], "critic_hidden": [512, 256, 128],
    },
}


def ppo_config(task: str, **overrides: Any) -> PPOConfig:
    """PPOConfig for `task`: the defaults, the task's TASK_PPO entry, then `overrides`
    (None values are ignored, so CLI options left unset keep the task's values)."""
    unknown = sorted(set(overrides) - set(PPOConfig.__dataclass_fields__))
    if unknown:
        raise ValueError(f"unknown PPO fields {unknown}")
    values = {**TASK_PPO.get(task, {}), **{k: v for k, v in overrides.items()
                                           if v is not None}}
    return PPOConfig(**values)


def ppo_fields(values: dict[str, Any]) -> dict[str, Any]:
    """`values` checked against PPOConfig's fields and their annotated types (an int field
    takes an int, a float field a number, `list[int]` positive integers, `X | None` also
    null); ValueError names the field, what was wrong and the valid fields."""
    hints = typing.get_type_hints(PPOConfig)
    for key, value in values.items():
        if key not in hints:
            raise ValueError(f"{key!r} is not a PPO field (valid: {', '.join(hints)})")
        if not _accepts(hints[key], value):
            raise ValueError(f"{key}={value!r}: expected {_describe(hints[key])}")
    return dict(values)


def _accepts(hint: Any, value: Any) -> bool:
    """Whether `value` (parsed from the command line) fits the annotation `hint`."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return any(_accepts(h, value) for h in typing.get_args(hint))
    if hint is type(None):
        return value is None
    if isinstance(value, bool) or hint is bool:
        return hint is bool and isinstance(value, bool)
    if hint is float:
        return isinstance(value, (int, float))
    if typing.get_origin(hint) is list:
        return isinstance(value, list) and all(
            isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in value)
    return isinstance(value, hint)


def _describe(hint: Any) -> str:
    words = {int: "an integer", float: "a number", bool: "true or false", str: "a word",
             type(None): "null"}
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return " or ".join(_describe(h) for h in typing.get_args(hint))
    if typing.get_origin(hint) is list:
        return "a list of positive integers"
    return words[hint]


def checkpoint_path(weights: Path) -> Path:
    """The training checkpoint beside a weights file: TASK.pt -> TASK.ckpt.pt."""
    weights = Path(weights)
    return weights.with_name(weights.stem + ".ckpt.pt")


def read_checkpoint(path: Path) -> dict[str, Any]:
    """A training checkpoint's dict (weights_only: plain tensors, numbers and strings)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no training checkpoint at {path} to resume from")
    blob = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(blob, dict) or blob.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not a fleetpipe PPO checkpoint")
    return blob


CHECKPOINT_FORMAT = "fleetpipe-ppo-checkpoint/1"


class RunningMeanStd:
    """Per-feature mean and variance over all observations seen (parallel Welford)."""

    def __init__(self, dim: int) -> None:
        self.mean = np.zeros(dim)
        self.var = np.ones(dim)
        self.count = 1e-4

    def update(self, x: np.ndarray) -> None:
        batch_mean, batch_var, n = x.mean(0), x.var(0), x.shape[0]
        delta = batch_mean - self.mean
        total = self.count + n
        self.mean = self.mean + delta * n / total
        m2 = self.var * self.count + batch_var * n + delta**2 * self.count * n / total
        self.var = m2 / total
        self.count = total

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(self.var + 1e-8)


class ActorCritic(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, cfg: PPOConfig) -> None:
        super().__init__()
        self.actor = mlp([obs_dim, *cfg.hidden, act_dim])
        self.critic = mlp([obs_dim, *cfg.critic_hidden, 1])
        self.log_std = nn.Parameter(torch.full((act_dim,), cfg.init_log_std))
        # CleanRL's init: orthogonal, small last layer of the actor.
        for net, last_gain in ((self.actor, 0.01), (self.critic, 1.0)):
            linears = [m for m in net if isinstance(m, nn.Linear)]
            for i, layer in enumerate(linears):
                gain = last_gain if i == len(linears) - 1 else np.sqrt(2)
                nn.init.orthogonal_(layer.weight, gain)
                nn.init.zeros_(layer.bias)

    def value(self, z: torch.Tensor) -> torch.Tensor:
        return self.critic(z).squeeze(-1)

    def dist(self, z: torch.Tensor) -> torch.distributions.Normal:
        return torch.distributions.Normal(self.actor(z), self.log_std.exp())


def _trim_log(log_path: Path, iterations: int) -> None:
    """Keep the training log's lines up to the checkpoint's iteration: a run killed after
    its last checkpoint logged iterations that the resumed run does again (a line cut off
    by the kill goes too)."""
    kept = []
    for line in log_path.read_text().splitlines():
        try:
            if json.loads(line).get("iteration", 0) <= iterations:
                kept.append(line + "\n")
        except json.JSONDecodeError:
            continue
    write_text_atomic(log_path, "".join(kept))


def train_ppo(task_name: str, cfg: PPOConfig, out_path: Path, log_path: Path | None = None,
              task_config: dict[str, Any] | None = None,
              resume: bool = False) -> dict[str, Any]:
    """Train an expert for `task_name`; writes the expert to `out_path` and the training
    checkpoint beside it (`checkpoint_path(out_path)`, every `checkpoint_every`
    iterations, at the end and at `time_limit_s`), JSON lines to `log_path`. Returns the
    training summary; `summary["finished"]` is False when the time limit stopped it.

    resume: continue the run saved in the checkpoint (agent, optimiser, normaliser, env
    state, RNG states, episode statistics). Its learning fields must equal `cfg`'s
    (RUN_FIELDS may differ); on the CPU with the same device, the resumed run's weights
    are bit for bit those of an uninterrupted one.
    """
    from tasks.base import task_class
    from tasks.env import BACKENDS, TaskEnv

    ckpt_path = checkpoint_path(out_path)
    ckpt = read_checkpoint(ckpt_path) if resume else None
    if ckpt is not None:
        saved = PPOConfig(**ckpt["config"])
        differ = sorted(k for k in PPOConfig.__dataclass_fields__
                        if k not in RUN_FIELDS and getattr(saved, k) != getattr(cfg, k))
        if differ:
            raise ValueError(f"--resume: the checkpoint {ckpt_path} was trained with other "
                             f"values of {differ} (saved: "
                             f"{ {k: getattr(saved, k) for k in differ} })")
        if ckpt["task"] != task_name:
            raise ValueError(f"{ckpt_path} is a checkpoint of {ckpt['task']!r}")

    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.torch_threads)
    device = torch.device(cfg.device)
    task = task_class(task_name)(task_config)
    if cfg.physics not in BACKENDS:
        raise ValueError(f"physics must be 'cpu' or 'gpu', got {cfg.physics!r}")
    env = TaskEnv(task, n=cfg.n_envs, seed=cfg.seed, backend=cfg.physics,
                  nthread=cfg.physics_threads)
    n, d, a, horizon = cfg.n_envs, env.obs_dim, env.act_dim, cfg.horizon
    agent = ActorCritic(d, a, cfg).to(device)
    optimizer = torch.optim.Adam(agent.parameters(), lr=cfg.lr, eps=1e-5)
    obs_rms = RunningMeanStd(d)
    batch = n * horizon
    iterations = max(1, cfg.total_steps // batch)
    minibatch = batch // cfg.minibatches

    def normalise(x: np.ndarray) -> torch.Tensor:
        z = ((x - obs_rms.mean) / obs_rms.std).clip(-cfg.obs_clip, cfg.obs_clip)
        return torch.as_tensor(z, dtype=torch.float32, device=device)

    def export() -> Expert:
        # Building the Expert initialises fresh layers from the torch generator; a forked
        # generator keeps the run's random stream independent of when weights are saved.
        with torch.random.fork_rng(devices=[]):
            expert = Expert(d, a, cfg.hidden, obs_rms.mean, obs_rms.std, cfg.obs_clip,
                            env.action_low, env.action_high, task=task_name)
        expert.net.load_state_dict(agent.actor.state_dict())
        return expert

    if cfg.lr_schedule not in ("linear", "adaptive"):
        raise ValueError(f"lr_schedule must be 'linear' or 'adaptive', got "
                         f"{cfg.lr_schedule!r}")

    def set_lr(lr: float) -> None:
        for group in optimizer.param_groups:
            group["lr"] = lr

    obs_buf = np.zeros((horizon, n, d), dtype=np.float32)
    act_buf = torch.zeros((horizon, n, a), device=device)
    logp_buf = torch.zeros((horizon, n), device=device)
    val_buf = torch.zeros((horizon, n), device=device)
    rew_buf = torch.zeros((horizon, n), device=device)
    term_buf = torch.zeros((horizon, n), device=device)  # episode ended after this step

    if ckpt is None:
        obs = env.reset(None)
        obs_rms.update(obs)
        prev_action = np.zeros((n, a))  # clipped action of the previous step (0 at a reset)
        episodes: list[tuple[float, bool, int]] = []  # (return, violation, successes)
        n_episodes, done_iterations, wall_before = 0, 0, 0.0
        history: list[dict[str, Any]] = []
        timing = {"physics_s": 0.0, "policy_s": 0.0, "update_s": 0.0}
    else:
        agent.load_state_dict(ckpt["agent"])
        optimizer.load_state_dict(ckpt["optimizer"])
        obs_rms.mean = ckpt["obs_rms"]["mean"].numpy().copy()
        obs_rms.var = ckpt["obs_rms"]["var"].numpy().copy()
        obs_rms.count = float(ckpt["obs_rms"]["count"])
        env.load_state_dict(ckpt["env"])
        obs = ckpt["obs"].numpy().copy()
        prev_action = ckpt["prev_action"].numpy().copy()
        episodes = [tuple(e) for e in ckpt["episodes"]["recent"].tolist()]
        episodes = [(float(r), bool(v), int(s)) for r, v, s in episodes]
        n_episodes = int(ckpt["episodes"]["count"])
        done_iterations, wall_before = int(ckpt["iteration"]), float(ckpt["wall_s"])
        history = list(ckpt["history"])
        timing = dict(ckpt["timing"])
        torch.set_rng_state(ckpt["rng"]["torch"])
        if device.type == "cuda" and ckpt["rng"].get("cuda") is not None:
            torch.cuda.set_rng_state(ckpt["rng"]["cuda"], device)

    def save_checkpoint(it: int, wall_s: float) -> None:
        rng = {"torch": torch.get_rng_state(),
               "cuda": torch.cuda.get_rng_state(device) if device.type == "cuda" else None}
        recent = torch.tensor(episodes[-EPISODE_WINDOW:], dtype=torch.float64).reshape(-1, 3)
        blob = {
            "format": CHECKPOINT_FORMAT, "task": task_name, "config": asdict(cfg),
            "iteration": it, "steps": it * batch, "wall_s": wall_s,
            "agent": {k: v.detach().cpu() for k, v in agent.state_dict().items()},
            "optimizer": _to_cpu(optimizer.state_dict()),
            "obs_rms": {"mean": torch.from_numpy(obs_rms.mean.copy()),
                        "var": torch.from_numpy(obs_rms.var.copy()),
                        "count": float(obs_rms.count)},
            "env": env.state_dict(), "obs": torch.from_numpy(obs.copy()),
            "prev_action": torch.from_numpy(np.array(prev_action)),  # its dtype too
            "episodes": {"count": n_episodes, "recent": recent},
            "history": history, "timing": timing, "rng": rng,
        }
        write_atomic(ckpt_path, lambda f: torch.save(blob, f))

    hardware = {  # of this call (a resumed run records its last call's)
        "cpus": os.cpu_count(), "physics": cfg.physics,
        "physics_threads": getattr(env.backend, "nthread", None),
        "nets": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
        "platform": platform.platform(terse=True),
    }
    if log_path is not None:
        Path(log_path).parent.mkdir(parents=True, exist_ok=True)
        if ckpt is not None and Path(log_path).exists():
            _trim_log(Path(log_path), done_iterations)
    log_file = open(log_path, "a") if log_path is not None else None
    started = time.perf_counter()
    finished = True
    it = done_iterations
    for it in range(done_iterations + 1, iterations + 1):
        if cfg.lr_schedule == "linear":
            set_lr(cfg.lr * (1.0 - (it - 1) / iterations))
        # Rollout.
        for t in range(horizon):
            t0 = time.perf_counter()
            obs_buf[t] = obs
            with torch.no_grad():
                z = normalise(obs)
                dist = agent.dist(z)
                action = dist.sample()
                logp_buf[t] = dist.log_prob(action).sum(-1)
                val_buf[t] = agent.value(z)
            act_buf[t] = action
            applied = action.cpu().numpy().clip(env.action_low, env.action_high)
            t1 = time.perf_counter()
            step = env.step(applied)
            t2 = time.perf_counter()
            rate = ((applied - prev_action) ** 2).mean(1)
            reward = (step.reward - cfg.action_rate_penalty * rate) * cfg.reward_scale
            truncated = step.done  # timeout or success, never a violation
            ended = step.done | step.violation
            if truncated.any():  # bootstrap the cut-off tail from the value estimate
                with torch.no_grad():
                    tail = agent.value(normalise(step.obs[truncated])).cpu().numpy()
                reward = reward.copy()
                reward[truncated] += cfg.gamma * tail
            rew_buf[t] = torch.as_tensor(reward, dtype=torch.float32, device=device)
            term_buf[t] = torch.as_tensor(ended, dtype=torch.float32, device=device)
            for i in np.flatnonzero(ended):  # successes: goals reached in the episode
                episodes.append((float(env.episode_return[i]), bool(step.violation[i]),
                                 int(env.episode_successes[i])))
            n_episodes += int(ended.sum())
            if len(episodes) > 2 * EPISODE_WINDOW:
                del episodes[:-EPISODE_WINDOW]
            prev_action = np.where(ended[:, None], 0.0, applied)
            t3 = time.perf_counter()
            obs = env.reset(ended) if ended.any() else step.obs
            t4 = time.perf_counter()
            timing["physics_s"] += (t2 - t1) + (t4 - t3)
            timing["policy_s"] += (t1 - t0) + (t3 - t2)
        t_update = time.perf_counter()
        obs_rms.update(obs_buf.reshape(-1, d))

        # GAE over the rollout (term_buf[t] cuts the recursion at episode ends).
        with torch.no_grad():
            next_value = agent.value(normalise(obs))
            advantages = torch.zeros_like(rew_buf)
            last = torch.zeros(n, device=device)
            for t in reversed(range(horizon)):
                nonterminal = 1.0 - term_buf[t]
                value_next = next_value if t == horizon - 1 else val_buf[t + 1]
                delta = rew_buf[t] + cfg.gamma * value_next * nonterminal - val_buf[t]
                last = delta + cfg.gamma * cfg.gae_lambda * nonterminal * last
                advantages[t] = last
            returns = advantages + val_buf

        # Update (observations re-normalised with the refreshed statistics, as CleanRL's
        # wrapper would see them next time).
        b_z = normalise(obs_buf.reshape(-1, d))
        b_act, b_logp = act_buf.reshape(-1, a), logp_buf.reshape(-1)
        b_adv, b_ret = advantages.reshape(-1), returns.reshape(-1)
        clipfracs, kls = [], []
        for _ in range(cfg.epochs):
            epoch_kls = []
            perm = torch.randperm(batch, device=device)
            for start in range(0, batch, minibatch):
                idx = perm[start:start + minibatch]
                dist = agent.dist(b_z[idx])
                logp = dist.log_prob(b_act[idx]).sum(-1)
                ratio = (logp - b_logp[idx]).exp()
                adv = b_adv[idx]
                adv = (adv - adv.mean()) / (adv.std() + 1e-8)
                pg_loss = torch.max(-adv * ratio,
                                    -adv * ratio.clamp(1 - cfg.clip, 1 + cfg.clip)).mean()
                v_loss = 0.5 * ((agent.value(b_z[idx]) - b_ret[idx]) ** 2).mean()
                entropy = dist.entropy().sum(-1).mean()
                loss = pg_loss + cfg.vf_coef * v_loss - cfg.ent_coef * entropy
                optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(agent.parameters(), cfg.max_grad_norm)
                optimizer.step()
                with torch.no_grad():
                    epoch_kls.append(((ratio - 1) - (logp - b_logp[idx])).mean())
                    clipfracs.append(((ratio - 1).abs() > cfg.clip).float().mean())
            kls += epoch_kls
            if cfg.lr_schedule == "adaptive":
                epoch_kl = float(torch.stack(epoch_kls).mean())
                lr_now = optimizer.param_groups[0]["lr"]
                if epoch_kl > 2 * cfg.kl_target:
                    set_lr(max(lr_now / 1.5, 1e-6))
                elif epoch_kl < cfg.kl_target / 2:
                    set_lr(min(lr_now * 1.5, 1e-2))
        kl, clipfrac = float(torch.stack(kls).mean()), float(torch.stack(clipfracs).mean())
        timing["update_s"] += time.perf_counter() - t_update

        wall_s = wall_before + time.perf_counter() - started
        out_of_time = (cfg.time_limit_s is not None and (
            time.perf_counter() - started >= cfg.time_limit_s)) or (
            cfg.stop_after is not None and it - done_iterations >= cfg.stop_after)
        if it % cfg.log_every == 0 or it == iterations or out_of_time:
            recent = episodes[-EPISODE_WINDOW:]
            record = {
                "iteration": it, "steps": it * batch, "wall_s": round(wall_s, 1),
                "steps_per_s": round((it - done_iterations) * batch
                                     / (time.perf_counter() - started)),
                "episodes": n_episodes,
                "mean_return": float(np.mean([e[0] for e in recent])) if recent else None,
                "violation_rate": float(np.mean([e[1] for e in recent])) if recent else None,
                "success_rate": float(np.mean([e[2] > 0 for e in recent])) if recent else None,
                # Goals reached per episode (allegro_hand; 0 or 1 where a success ends it).
                "successes_per_episode": (float(np.mean([e[2] for e in recent])) if recent
                                          else None),
                "value_loss": float(v_loss.detach()), "approx_kl": kl, "clipfrac": clipfrac,
                "lr": optimizer.param_groups[0]["lr"],
                "std": [round(float(s), 4) for s in agent.log_std.detach().exp()],
                **{k: round(v, 1) for k, v in timing.items()},
            }
            history.append(record)
            if log_file is not None:
                log_file.write(json.dumps(record) + "\n")
                log_file.flush()
        if it % cfg.checkpoint_every == 0 or it == iterations or out_of_time:
            info = {"config": asdict(cfg), "iterations": it, "steps": it * batch,
                    "wall_s": wall_s, "hardware": hardware, "last": history[-1:]}
            save_expert(export(), out_path, info)
            save_checkpoint(it, wall_s)
        if out_of_time and it < iterations:
            finished = False
            break
    if log_file is not None:
        log_file.close()
    wall_s = wall_before + time.perf_counter() - started
    summary = {"config": asdict(cfg), "iterations": it, "steps": it * batch,
               "wall_s": wall_s, "hardware": hardware, "timing": timing,
               "last": history[-1:],
               "finished": finished}
    save_expert(export(), out_path, {k: v for k, v in summary.items() if k != "finished"})
    if it > done_iterations:
        save_checkpoint(it, wall_s)
    return summary


EPISODE_WINDOW = 500  # episodes the logged statistics average over


def hardware(device: torch.device) -> str:
    """Where a run trains, for its report: CPU cores this process may use (and the CPU's
    model where Linux says), and the GPU of the nets if any."""
    import os
    import platform

    from tasks.backend_cpu import default_threads

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            names = [line.split(":", 1)[1].strip() for line in f if line.startswith("model name")]
        cpu = names[0] if names else cpu
    except OSError:
        pass
    text = f"{default_threads()} of {os.cpu_count()} CPU cores ({cpu})"
    if device.type == "cuda":
        text += f", nets on {torch.cuda.get_device_name(device)}"
    return text


def _to_cpu(x: Any) -> Any:
    """A state dict's tensors moved to the CPU (nested dicts and lists kept)."""
    if isinstance(x, torch.Tensor):
        return x.detach().cpu()
    if isinstance(x, dict):
        return {k: _to_cpu(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return type(x)(_to_cpu(v) for v in x)
    return x
