"""The expert policy network, its weight file format, and `load_expert`.

An expert is a deterministic MLP (the PPO actor's mean) behind a fixed observation
normaliser: a = clip(mlp((clip((obs - mean) / std, -c, c)), low, high). Weight files are
plain dicts of tensors and numbers, saved atomically and loaded with
`torch.load(weights_only=True)`; `artifacts/experts/<task>.pt` holds the shipped ones.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from tasks.atomic import write_atomic

FORMAT = "fleetpipe-expert/1"


def experts_dir() -> Path:
    """artifacts/experts/ of this checkout."""
    from tasks.paths import ARTIFACTS

    return ARTIFACTS / "experts"


def expert_path(task: str) -> Path:
    return experts_dir() / f"{task}.pt"


def mlp(sizes: list[int], activation: type[nn.Module] = nn.Tanh) -> nn.Sequential:
    """Linear layers of `sizes` with `activation` between them (none after the last)."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(activation())
    return nn.Sequential(*layers)


class Expert(nn.Module):
    """obs (N, D) -> actions (N, A) in [low, high]; numpy in, numpy float32 out."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: list[int], obs_mean: np.ndarray,
                 obs_std: np.ndarray, obs_clip: float, action_low: np.ndarray,
                 action_high: np.ndarray, task: str = "") -> None:
        super().__init__()
        self.task, self.obs_dim, self.act_dim = task, obs_dim, act_dim
        self.hidden, self.obs_clip = list(hidden), float(obs_clip)
        self.net = mlp([obs_dim, *hidden, act_dim])
        self.register_buffer("obs_mean", torch.as_tensor(obs_mean, dtype=torch.float32))
        self.register_buffer("obs_std", torch.as_tensor(obs_std, dtype=torch.float32))
        self.register_buffer("low", torch.as_tensor(action_low, dtype=torch.float32))
        self.register_buffer("high", torch.as_tensor(action_high, dtype=torch.float32))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        z = ((obs - self.obs_mean) / self.obs_std).clamp(-self.obs_clip, self.obs_clip)
        return torch.maximum(torch.minimum(self.net(z), self.high), self.low)

    @torch.no_grad()
    def __call__(self, obs: Any) -> Any:  # type: ignore[override]
        if isinstance(obs, torch.Tensor):
            return self.forward(obs)
        obs = np.asarray(obs, dtype=np.float32)
        if obs.ndim != 2 or obs.shape[1] != self.obs_dim:
            raise ValueError(f"expert {self.task!r}: obs must have shape (N, "
                             f"{self.obs_dim}), got {obs.shape}")
        device = self.obs_mean.device
        out = self.forward(torch.from_numpy(obs).to(device))
        return out.cpu().numpy()

    def to_file_dict(self, train_info: dict[str, Any] | None = None) -> dict[str, Any]:
        return {
            "format": FORMAT, "task": self.task, "obs_dim": self.obs_dim,
            "act_dim": self.act_dim, "hidden": self.hidden, "obs_clip": self.obs_clip,
            "state_dict": {k: v.detach().cpu() for k, v in self.state_dict().items()},
            "train": train_info or {},
        }


def save_expert(expert: Expert, path: os.PathLike, train_info: dict | None = None) -> None:
    """Write the expert's weight file atomically (temp file + rename)."""
    write_atomic(path, lambda f: torch.save(expert.to_file_dict(train_info), f))


def read_expert_file(path: os.PathLike) -> dict[str, Any]:
    """The weight file's dict (weights_only: no code runs on load)."""
    blob = torch.load(Path(path), map_location="cpu", weights_only=True)
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise ValueError(f"{path}: not a fleetpipe expert file (expected format {FORMAT!r})")
    return blob


def load_expert(task: str, device: str = "cpu", path: os.PathLike | None = None) -> Expert:
    """The trained expert of `task` (artifacts/experts/<task>.pt unless `path`), in eval
    mode on `device` ("cpu", "cuda", "auto")."""
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    path = Path(path) if path is not None else expert_path(task)
    if not path.exists():
        raise FileNotFoundError(f"no expert weights for task {task!r} at {path}; train one "
                                f"with `fleetpipe expert train {task}`")
    blob = read_expert_file(path)
    if blob["task"] != task:
        raise ValueError(f"{path} holds the expert of {blob['task']!r}, not {task!r}")
    state = blob["state_dict"]
    expert = Expert(blob["obs_dim"], blob["act_dim"], blob["hidden"],
                    state["obs_mean"].numpy(), state["obs_std"].numpy(), blob["obs_clip"],
                    state["low"].numpy(), state["high"].numpy(), task=task)
    expert.load_state_dict(state)
    return expert.to(device).eval()
