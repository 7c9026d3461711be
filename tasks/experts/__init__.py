"""Expert supervisors: PPO training (`ppo.py`), the policy and its weight files
(`policy.py`). Their evaluation against random and behaviour-cloned policies, and the
behaviour-cloning study, use the learner and so live above it: workers/expert_eval.py,
workers/bc_study.py."""

from tasks.experts.policy import Expert, expert_path, load_expert, save_expert

__all__ = ["Expert", "expert_path", "load_expert", "save_expert"]
