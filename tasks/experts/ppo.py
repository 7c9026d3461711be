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
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from tasks.experts.policy import Expert, mlp, save_expert


@dataclass
class PPOConfig:
    total_steps: int = 20_000_000  # robot-steps
    n_envs: int = 256
    horizon: int = 32  # steps per env per rollout
    epochs: int = 5
    minibatches: int = 4
    lr: float = 3e-4
    gamma: float = 0.995  # ~2 s horizon: catching a fast ball pays off seconds later
    gae_lambda: float = 0.95
    clip: float = 0.2
    vf_coef: float = 0.5
    ent_coef: float = 0.0
    max_grad_norm: float = 0.5
    reward_scale: float = 0.1  # keeps value targets O(1)
    # Training-only shaping: minus this times the mean squared change of the (clipped)
    # action between steps. Without it PPO settles on a bang-bang controller that shakes
    # the tray and the ball (and loses task reward the policy cannot attribute to noise).
    action_rate_penalty: float = 0.1
    init_log_std: float = -0.5
    hidden: list[int] = field(default_factory=lambda: [64, 64])
    critic_hidden: list[int] = field(default_factory=lambda: [128, 128])
    obs_clip: float = 10.0
    seed: int = 0
    device: str = "cpu"
    torch_threads: int = 1  # physics takes the cores; the nets are small
    physics_threads: int | None = None  # MuJoCo threads; None: all cores
    log_every: int = 10  # iterations
    checkpoint_every: int = 50  # iterations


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


def train_ppo(task_name: str, cfg: PPOConfig, out_path: Path, log_path: Path | None = None,
              task_config: dict[str, Any] | None = None) -> dict[str, Any]:
    """Train an expert for `task_name`; writes the expert to `out_path` (checkpoints on the
    way) and JSON lines to `log_path`. Returns the training summary."""
    from tasks.base import task_class
    from tasks.env import TaskEnv

    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.torch_threads)
    device = torch.device(cfg.device)
    task = task_class(task_name)(task_config)
    env = TaskEnv(task, n=cfg.n_envs, seed=cfg.seed, nthread=cfg.physics_threads)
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
        expert = Expert(d, a, cfg.hidden, obs_rms.mean, obs_rms.std, cfg.obs_clip,
                        env.action_low, env.action_high, task=task_name)
        expert.net.load_state_dict(agent.actor.state_dict())
        return expert

    obs_buf = np.zeros((horizon, n, d), dtype=np.float32)
    act_buf = torch.zeros((horizon, n, a), device=device)
    logp_buf = torch.zeros((horizon, n), device=device)
    val_buf = torch.zeros((horizon, n), device=device)
    rew_buf = torch.zeros((horizon, n), device=device)
    term_buf = torch.zeros((horizon, n), device=device)  # episode ended after this step

    if log_path is not None:
        Path(log_path).parent.mkdir(parents=True, exist_ok=True)
    log_file = open(log_path, "a") if log_path is not None else None
    obs = env.reset(None)
    obs_rms.update(obs)
    prev_action = np.zeros((n, a))  # clipped action of the previous step (0 at a reset)
    episodes: list[tuple[float, bool, bool]] = []  # (return, violation, success)
    started = time.perf_counter()
    history: list[dict[str, Any]] = []
    for it in range(1, iterations + 1):
        for group in optimizer.param_groups:
            group["lr"] = cfg.lr * (1.0 - (it - 1) / iterations)
        # Rollout.
        for t in range(horizon):
            obs_buf[t] = obs
            with torch.no_grad():
                z = normalise(obs)
                dist = agent.dist(z)
                action = dist.sample()
                logp_buf[t] = dist.log_prob(action).sum(-1)
                val_buf[t] = agent.value(z)
            act_buf[t] = action
            applied = action.cpu().numpy().clip(env.action_low, env.action_high)
            step = env.step(applied)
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
            for i in np.flatnonzero(ended):
                episodes.append((float(env.episode_return[i]), bool(step.violation[i]),
                                 bool(step.success[i])))
            prev_action = np.where(ended[:, None], 0.0, applied)
            obs = env.reset(ended) if ended.any() else step.obs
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
                    kls.append(float(((ratio - 1) - (logp - b_logp[idx])).mean()))
                    clipfracs.append(float(((ratio - 1).abs() > cfg.clip).float().mean()))

        if it % cfg.log_every == 0 or it == iterations:
            recent = episodes[-500:]
            record = {
                "iteration": it, "steps": it * batch,
                "wall_s": round(time.perf_counter() - started, 1),
                "steps_per_s": round(it * batch / (time.perf_counter() - started)),
                "episodes": len(episodes),
                "mean_return": float(np.mean([e[0] for e in recent])) if recent else None,
                "violation_rate": float(np.mean([e[1] for e in recent])) if recent else None,
                "success_rate": float(np.mean([e[2] for e in recent])) if recent else None,
                "value_loss": float(v_loss.detach()), "approx_kl": float(np.mean(kls)),
                "clipfrac": float(np.mean(clipfracs)),
                "std": [round(float(s), 4) for s in agent.log_std.detach().exp()],
            }
            history.append(record)
            if log_file is not None:
                log_file.write(json.dumps(record) + "\n")
                log_file.flush()
        if it % cfg.checkpoint_every == 0 or it == iterations:
            save_expert(export(), out_path, {"config": asdict(cfg), "iterations": it,
                                             "steps": it * batch, "last": history[-1:]})
    if log_file is not None:
        log_file.close()
    summary = {"config": asdict(cfg), "iterations": iterations, "steps": iterations * batch,
               "wall_s": time.perf_counter() - started, "last": history[-1:]}
    save_expert(export(), out_path, summary)
    return summary
