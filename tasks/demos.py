"""Demonstration data generated from the trained experts, cached under artifacts/cache/.

- `expert_demonstrations(task)`: 5000 (state, expert action) pairs for the learner's
  behaviour-cloning pretraining (rules.md#learner-pretraining), collected as an offline
  fleet run would collect them: the expert drives a fresh fleet of `worlds` = 100 robots for
  50 steps (episodes that end reset at once) and every visited (state, action) pair is kept. For
  ball_balance that is the first 0.5 s of 100 episodes: drops and catches, little steady
  balancing. `worlds` is an option: 10 worlds x 500 steps cover whole episodes instead
  (the BC policy then matches the expert almost exactly; artifacts/experts/*.md).
- `noisy_transitions(task)`: 20,000 transitions (s, a, violation, s', done, success) of a
  noisy expert, a = clip(expert(s) + 0.25 * half_range * N(0, 1)), for the safety critic.
  violation: the constraint is broken in s'. done: the episode ended at s' by timeout,
  success or violation (a violation is terminal for the critic's bootstrap, as in
  Recovery RL). Worlds whose episode ended reset before the next step.

Deterministic per seed (numpy Generator for the env and the noise; the expert is a fixed
network). The cache key holds the task, sizes, noise, seed and the expert file's hash, so a
retrained expert never serves stale data. Writes are atomic (temp file + rename).
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import NamedTuple

import numpy as np

from tasks.atomic import write_atomic

DEMO_PAIRS = 5000
NOISY_TRANSITIONS = 20_000
NOISE = 0.25
DEMO_WORLDS = 100  # the paper's fleet size
DEMO_STEPS = DEMO_PAIRS // DEMO_WORLDS  # steps per world from a fresh reset: 50 (drops, catches)
_NOISY_WORLDS = 40
# Demo envs draw from seed streams apart from evaluation's and the fleet's seeds.
_DEMO_STREAM, _NOISY_STREAM = 71, 72


class NoisyTransitions(NamedTuple):
    """k transitions: obs (k, D) f32, act (k, A) f32, violation (k,) bool, next_obs (k, D)
    f32, done (k,) bool, success (k,) bool. Unpacks into `Learner.pretrain_critic(*t)`."""

    obs: np.ndarray
    act: np.ndarray
    violation: np.ndarray
    next_obs: np.ndarray
    done: np.ndarray
    success: np.ndarray


def cache_dir() -> Path:
    from tasks.paths import ARTIFACTS

    return ARTIFACTS / "cache" / "demos"


def _expert_hash(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()[:12]


def _save_npz_atomic(path: Path, arrays: dict[str, np.ndarray]) -> None:
    write_atomic(path, lambda f: np.savez(f, **arrays))


def _env_and_expert(task: str, n: int, seed: int, stream: int, expert_file: Path | None,
                    task_config: dict | None = None):
    from tasks.base import make_task
    from tasks.experts.policy import expert_path, load_expert

    path = Path(expert_file) if expert_file is not None else expert_path(task)
    expert = load_expert(task, device="cpu", path=path)
    env_seed = int(np.random.SeedSequence([seed, stream]).generate_state(1)[0])
    return make_task(task, n, seed=env_seed, config=task_config), expert, path


def generate_expert_demonstrations(task: str, n_pairs: int = DEMO_PAIRS, seed: int = 0,
                                   expert_file: Path | None = None,
                                   worlds: int = DEMO_WORLDS,
                                   task_config: dict | None = None
                                   ) -> tuple[np.ndarray, np.ndarray]:
    """(obs (k, D) float32, act (k, A) float32) of the expert on its own states, no cache.
    task_config: overrides of the task's config for the demo envs (the BC study's designs)."""
    env, expert, _ = _env_and_expert(task, worlds, seed, _DEMO_STREAM, expert_file,
                                     task_config)
    steps = -(-n_pairs // env.n)  # ceil
    obs_log = np.zeros((steps, env.n, env.obs_dim), dtype=np.float32)
    act_log = np.zeros((steps, env.n, env.act_dim), dtype=np.float32)
    obs = env.reset(None)
    for t in range(steps):
        act = expert(obs)
        obs_log[t], act_log[t] = obs, act
        step = env.step(act)
        ended = step.done | step.violation
        obs = env.reset(ended) if ended.any() else step.obs
    return (obs_log.reshape(-1, env.obs_dim)[:n_pairs],
            act_log.reshape(-1, env.act_dim)[:n_pairs])


def generate_noisy_transitions(task: str, n: int = NOISY_TRANSITIONS, noise: float = NOISE,
                               seed: int = 0, expert_file: Path | None = None
                               ) -> NoisyTransitions:
    """`n` noisy-expert transitions (see the module docstring), no cache."""
    env, expert, _ = _env_and_expert(task, _NOISY_WORLDS, seed, _NOISY_STREAM, expert_file)
    rng = np.random.default_rng(np.random.SeedSequence([seed, _NOISY_STREAM, 1]))
    half = (env.action_high - env.action_low) / 2
    steps = -(-n // env.n)
    shape = (steps, env.n)
    obs_log = np.zeros((*shape, env.obs_dim), dtype=np.float32)
    next_log = np.zeros_like(obs_log)
    act_log = np.zeros((*shape, env.act_dim), dtype=np.float32)
    viol_log = np.zeros(shape, dtype=bool)
    done_log = np.zeros(shape, dtype=bool)
    succ_log = np.zeros(shape, dtype=bool)
    obs = env.reset(None)
    for t in range(steps):
        act = expert(obs) + noise * half * rng.standard_normal((env.n, env.act_dim))
        act = act.clip(env.action_low, env.action_high).astype(np.float32)
        step = env.step(act)
        ended = step.done | step.violation
        obs_log[t], act_log[t], next_log[t] = obs, act, step.obs
        viol_log[t], done_log[t], succ_log[t] = step.violation, ended, step.success
        obs = env.reset(ended) if ended.any() else step.obs

    def flat(x: np.ndarray) -> np.ndarray:
        return x.reshape(steps * env.n, *x.shape[2:])[:n]

    return NoisyTransitions(flat(obs_log), flat(act_log), flat(viol_log), flat(next_log),
                            flat(done_log), flat(succ_log))


def expert_demonstrations(task: str, n_pairs: int = DEMO_PAIRS, seed: int = 0,
                          expert_file: Path | None = None, cache: bool = True,
                          worlds: int = DEMO_WORLDS) -> tuple[np.ndarray, np.ndarray]:
    """Cached `generate_expert_demonstrations`: (obs (k, D), act (k, A)) float32."""
    from tasks.experts.policy import expert_path

    path = Path(expert_file) if expert_file is not None else expert_path(task)
    key = f"{task}-pairs-n{n_pairs}-w{worlds}-s{seed}-{_expert_hash(path)}.npz"
    file = cache_dir() / key
    if cache and file.exists():
        with np.load(file) as z:
            return z["obs"], z["act"]
    obs, act = generate_expert_demonstrations(task, n_pairs, seed, path, worlds)
    if cache:
        _save_npz_atomic(file, {"obs": obs, "act": act})
    return obs, act


def noisy_transitions(task: str, n: int = NOISY_TRANSITIONS, noise: float = NOISE,
                      seed: int = 0, expert_file: Path | None = None, cache: bool = True
                      ) -> NoisyTransitions:
    """Cached `generate_noisy_transitions`."""
    from tasks.experts.policy import expert_path

    path = Path(expert_file) if expert_file is not None else expert_path(task)
    key = f"{task}-noisy-n{n}-e{noise:g}-s{seed}-{_expert_hash(path)}.npz"
    file = cache_dir() / key
    if cache and file.exists():
        with np.load(file) as z:
            return NoisyTransitions(*(z[f] for f in NoisyTransitions._fields))
    data = generate_noisy_transitions(task, n, noise, seed, path)
    if cache:
        _save_npz_atomic(file, data._asdict())
    return data


def demo_worlds(n_pairs: int) -> int:
    """Worlds for `n_pairs` pretraining pairs at DEMO_STEPS steps each: ceil(n / 50), so that
    fewer pairs mean fewer episodes of the same kind (500 pairs: 10 worlds x 50 steps, the
    BC study's "500 pairs"), not shorter ones; 5000 pairs are the 100 worlds of
    rules.md#demonstrations."""
    if int(n_pairs) != n_pairs or n_pairs < 1:
        raise ValueError(f"n_pairs must be an integer >= 1, got {n_pairs!r}")
    return -(-int(n_pairs) // DEMO_STEPS)


def pretraining_pairs(task: str, n_pairs: int = DEMO_PAIRS, seed: int = 0,
                      expert_file: Path | None = None, cache: bool = True
                      ) -> tuple[np.ndarray, np.ndarray]:
    """The learner's BC pretraining pairs (obs (k, D), act (k, A)) float32: `n_pairs` expert
    pairs from `demo_worlds(n_pairs)` fresh worlds (cached as `expert_demonstrations`)."""
    return expert_demonstrations(task, n_pairs, seed, expert_file, cache,
                                 worlds=demo_worlds(n_pairs))
