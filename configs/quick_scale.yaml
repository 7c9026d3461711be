# The scale stage (configs/scale.yaml) at a size the CPU runs in CI: N = 20, 40, 80 robots
# with H = N / 20 = 1, 2, 4 humans, 100 steps, 2 seeds (the fewest a claim's interval
# needs), ball_balance, ASA, n-ASA, FD and Random on `always` and `mixed_scarce`:
# 3 x 4 x 2 x 2 = 48 jobs of 1-4 s each with the tiny learner below: 86 s for the 48 on
# this project's shared 2-core machine (one job at a time; 2026-12-21, commit 3a72760).
# The numbers say nothing about the question: in 100 steps no robot succeeds and every
# policy keeps every human busy (claim (e) is not testable, saturated); the sweep checks
# that the stage runs end to end and that its table, figure and claim are built.
# The learner: the tiny one below, sized by the scale stage's rule
# (rules.md#learner-fleet-scale) from these values: unchanged at N = 20 and 40 (H / 5 < 1,
# N x T <= 4096); at N = 80 the replay grows to N x T = 8000 and the event rings to 1000
# (10 MB a job: `fleetpipe sweep configs/quick_scale.yaml --stage scale --dry-run`).
# Thresholds: configs/quick_ball_balance.yaml's, measured on our signals at N = 20 (the paper's are
# never passed there); t_W at 175 / 1,000 of the run.
# Run: fleetpipe sweep configs/quick_scale.yaml --stage scale
extends: scale
name: quick_scale
description: "The scale stage at CI size: N = 20, 40, 80 robots, H = N / 20, 100 steps"
defaults:
  steps: 100
  backend: cpu
  device: cpu
  learner: {members: 2, hidden: 16, critic_hidden: 16, batch: 16, pretrain_pairs: 50,
            pretrain_steps: 10, critic_pretrain_steps: 5, replay_capacity: 4096,
            event_capacity: 512}
grid:
  seeds: [0, 1]
overrides:
  - match: {policy: fd}
    set: {policy_params: {t_W: 18, u_thresh: 0.0003, r_thresh: 0.5}}
  - match: {policy: [n_asa, asa]}
    set: {policy_params: {t_W: 18, u_thresh: 0.0003, r_thresh: 0.5, threshold: 0.01}}
  - match: {policy: random}
    set: {policy_params: {budget: 400}}   # 4 x 100: every human busy at every N
stages:
  scale: [20, 40, 80]
