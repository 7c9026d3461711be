"""Expert supervisors: PPO training (`ppo.py`), the policy and its weight files
(`policy.py`), evaluation against random and pretrained policies (`evaluate.py`)."""

from tasks.experts.policy import Expert, expert_path, load_expert, save_expert

__all__ = ["Expert", "expert_path", "load_expert", "save_expert"]
