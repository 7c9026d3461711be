"""The batched env the fleet drives: a task, a physics backend and per-world episode state.

`reset(mask)` starts new episodes in the masked worlds and returns every world's
observation; `step(actions)` applies actions, advances the physics one control step and
returns a `TaskStep`. The env never resets a world by itself: the caller resets worlds
that are done (timeout or success) or, after a hard reset, violating. Violation is sticky
until the world resets. In a task whose success does not end the episode
(`success_ends_episode` False, allegro_hand) a success draws the world a new goal within
the same step instead. Deterministic per seed: one numpy Generator draws every reset and
every new goal.

A world whose physics blew up in a step (the backend's `unstable()`: MuJoCo reset it, or
its state is not finite) is flagged violating that step, so it waits for a hard reset like
any violating robot; it is never a success, and its reward that step is 0. `unstable_steps`
counts such world-steps since the env was made.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tasks.records import ResetState, TaskStep

BACKENDS = ("cpu", "gpu")  # MuJoCo C; MuJoCo Warp (tasks/backend_gpu.py)
PORTABLE = ("qpos", "qvel", "ctrl")  # the physics state either backend can start from


class TaskEnv:
    """N worlds of `task` (a `tasks.base.Task`). Attributes: n, name, obs_dim, act_dim,
    episode_length, action_low / action_high (A,) float32, goal_conditioned; per world:
    elapsed (N,) int64 steps since reset, episode_return (N,) float64, violation (N,) bool,
    episode_successes (N,) int64 success events since reset (goals reached, for tasks
    whose success does not end the episode; else 0 or 1)."""

    def __init__(self, task: Any, n: int, seed: int, backend: str = "cpu",
                 nthread: int | None = None, engine: str = "batch",
                 device: str | None = None) -> None:
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")

        self.task = task
        self.backend_name = backend
        self.n = int(n)
        self.name = task.name
        self.obs_dim, self.act_dim = task.obs_dim, task.act_dim
        self.episode_length = task.episode_length
        self.goal_conditioned = task.goal_conditioned
        self.action_low, self.action_high = task.action_low, task.action_high
        if backend == "gpu":
            from tasks.backend_gpu import GpuBackend

            # Contact / constraint buffers sized per model (the task's measured maxima).
            self.backend = GpuBackend(task.model, self.n, device=device,
                                      nconmax=task.config.get("nconmax"),
                                      njmax=task.config.get("njmax"))
        else:
            from tasks.backend_cpu import CpuBackend

            self.backend = CpuBackend(task.model, self.n, nthread=nthread, engine=engine)
        self.rng = np.random.default_rng(seed)
        self.elapsed = np.zeros(self.n, dtype=np.int64)
        self.episode_return = np.zeros(self.n, dtype=np.float64)
        self.violation = np.zeros(self.n, dtype=bool)
        self.episode_successes = np.zeros(self.n, dtype=np.int64)
        self.unstable_steps = 0
        self.reset(None)

    def observe(self) -> np.ndarray:
        """Every world's observation now, (N, D) float32."""
        return np.asarray(self.task.observation(self.backend.physics()), dtype=np.float32)

    def reset(self, mask: np.ndarray | None = None) -> np.ndarray:
        """Reset the worlds where mask (N,) is True (all when None); returns obs (N, D)."""
        if mask is None:
            ids = np.arange(self.n)
        else:
            mask = np.asarray(mask)
            if mask.shape != (self.n,) or mask.dtype != bool:
                raise ValueError(f"reset mask must be a ({self.n},) bool array, got "
                                 f"shape {mask.shape} dtype {mask.dtype}")
            ids = np.flatnonzero(mask)
        if ids.size:
            self.backend.reset(ids, self._draw(ids, self.task.sample_reset))
            self.elapsed[ids] = 0
            self.episode_return[ids] = 0.0
            self.violation[ids] = False
            self.episode_successes[ids] = 0
        return self.observe()

    def _draw(self, ids: np.ndarray, sample: Any) -> Any:
        """`sample(rng, k)` for worlds `ids` (k,), in world order (one generator here;
        `tasks.packed_env` draws each job's worlds from its own)."""
        return sample(self.rng, ids.size)

    def step(self, actions: np.ndarray) -> TaskStep:
        """Apply actions (N, A) (clipped to the action box) for one control step."""
        actions = np.asarray(actions, dtype=np.float64)
        if actions.shape != (self.n, self.act_dim):
            raise ValueError(f"actions must have shape ({self.n}, {self.act_dim}), got "
                             f"{actions.shape}")
        if not np.isfinite(actions).all():
            raise ValueError("actions contain NaN or inf")
        actions = actions.clip(self.action_low, self.action_high)
        physics = self.backend.physics()
        ctrl = self.task.ctrl_from_action(actions, physics.ctrl)
        self.backend.step(ctrl, self.task.n_substeps)
        unstable = np.asarray(self.backend.unstable(), dtype=bool).copy()

        physics = self.backend.physics()
        reward = np.asarray(self.task.reward(physics), dtype=np.float64)
        self.violation |= np.asarray(self.task.violation(physics), dtype=bool)
        if unstable.any():  # a blown-up world: a violation with no reward, never a success
            self.unstable_steps += int(unstable.sum())
            self.violation |= unstable
            reward = np.where(unstable, 0.0, reward)
        self.elapsed += 1
        self.episode_return += reward
        timeout = self.elapsed == self.episode_length
        success = np.asarray(self.task.success(physics, self.episode_return, timeout,
                                               self.violation), dtype=bool) & ~unstable
        self.episode_successes += success
        if self.task.success_ends_episode:
            done = (timeout | success) & ~self.violation
        else:  # a goal reached: the next goal, seen in this step's observation
            done = timeout & ~self.violation
            if success.any():
                ids = np.flatnonzero(success)
                goals = self._draw(ids, self.task.sample_goals)
                self.backend.set_ctrl(ids, self.task.with_goals(physics.ctrl[ids], goals))
                physics = self.backend.physics()
        obs = np.asarray(self.task.observation(physics), dtype=np.float32)
        return TaskStep(obs, reward, self.violation.copy(), success, done, unstable)

    # --- checkpoints -----------------------------------------------------------------------
    def state_dict(self) -> dict:
        """The env's whole state as plain arrays and numbers (torch.save-able, loadable
        with weights_only): physics, episode bookkeeping and the reset generator. The
        physics is the backend's own form (exact); where that form is not qpos, qvel and
        ctrl (MuJoCo C's state rows), those are saved beside it (`portable`), so the
        other backend can go on from either."""
        import torch

        native = self.backend.get_state()
        extra = {}
        if not set(PORTABLE) <= set(native):
            physics = self.backend.physics()
            extra["portable"] = {k: torch.from_numpy(np.array(getattr(physics, k),
                                                              dtype=np.float64))
                                 for k in PORTABLE}
        return {
            "n": self.n, "task": self.name, "backend": self.backend_name,
            "physics": {k: torch.from_numpy(np.ascontiguousarray(v))
                        for k, v in native.items()},
            **extra,
            "elapsed": torch.from_numpy(self.elapsed.copy()),
            "episode_return": torch.from_numpy(self.episode_return.copy()),
            "violation": torch.from_numpy(self.violation.copy()),
            "episode_successes": torch.from_numpy(self.episode_successes.copy()),
            "rng": _generator_state(self.rng),
        }

    def load_state_dict(self, state: dict) -> None:
        """Continue from `state_dict()`'s output: on the CPU backend the next steps are bit
        for bit those the saved env would have taken. A state saved on the other backend
        loads as every world reset into its qpos, qvel and ctrl (solver warmstart lost)."""
        if state["task"] != self.name or int(state["n"]) != self.n:
            raise ValueError(f"env state of {state['task']!r} x {state['n']} worlds cannot "
                             f"load into {self.name!r} x {self.n}")
        saved_on = state.get("backend", "cpu")  # checkpoints older than the key: MuJoCo C
        if saved_on == self.backend_name:
            self.backend.set_state({k: v.numpy() for k, v in state["physics"].items()})
        else:
            p = state.get("portable", state["physics"])
            self.backend.reset(np.arange(self.n), ResetState(
                p["qpos"].numpy(), p["qvel"].numpy(), p["ctrl"].numpy()))
        self.elapsed[:] = state["elapsed"].numpy()
        self.episode_return[:] = state["episode_return"].numpy()
        self.violation[:] = state["violation"].numpy()
        if "episode_successes" in state:  # absent from checkpoints older than the count
            self.episode_successes[:] = state["episode_successes"].numpy()
        self.rng.bit_generator.state = _generator_from_state(state["rng"])


def _generator_state(rng: np.random.Generator) -> dict:
    """A numpy Generator's state with its big integers as decimal strings (the state of
    PCG64 holds 128-bit integers; strings keep checkpoints plain and version-proof)."""
    def encode(x):
        if isinstance(x, dict):
            return {k: encode(v) for k, v in x.items()}
        return str(x) if isinstance(x, int) and not isinstance(x, bool) else x

    return encode(rng.bit_generator.state)


def _generator_from_state(state: dict) -> dict:
    def decode(key, x):
        if isinstance(x, dict):
            return {k: decode(k, v) for k, v in x.items()}
        return x if key == "bit_generator" else int(x)

    return decode("", state)
