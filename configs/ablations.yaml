# Ablations (rules.md#ablations, paper Figures 11-13): ASA on the `always` network, 3 seeds,
# every task; each stage varies one parameter, the others stay at their defaults.
# 5 values x 4 tasks x 3 seeds = 60 jobs per stage. The stages share their default cell
# (n_humans 5, t_T 5, t_R 5, 5000 pretraining pairs), which runs once.
# pretrain_pairs (beyond the paper): the expert pairs of the robots' BC pretraining
# (`learner: {pretrain_pairs: N}`, ceil(N/50) worlds x 50 steps). On ball_balance the 5000
# pairs of rules.md#learner-pretraining give a robot policy as good as the expert (success
# 0.95 vs 0.95), 500 pairs one far below it (0.15, artifacts/experts/ball_balance.bc_study.md):
# the learning regime, in which the humans' teaching, and so the allocation, decides success.
# 3 x 4 x 3 = 36 jobs, 12 of them the shared default cell: 180 distinct jobs in all.
# Run one stage: fleetpipe sweep configs/ablations.yaml --stage n_human|t_T|t_R|pretrain_pairs
# Fleet size (N robots with N / 20 humans, beyond the paper): configs/scale.yaml, stage scale.
name: ablations
description: "ASA ablations over the number of humans, t_T, t_R and pretraining pairs"
defaults:
  n_robots: 100
  n_humans: 5
  steps: 10000
  t_T: 5
  t_R: 5
  t_B: 5
  backend: cpu
  device: cpu
grid:
  tasks: [ball_balance, humanoid, anymal, allegro_hand]
  networks: [always]
  policies: [asa]
  seeds: [0, 1, 2]
stages:
  n_human: [1, 5, 10, 25, 50]     # Figure 11
  t_T: [1, 5, 25, 100, 500]       # Figure 12
  t_R: [1, 5, 10, 25, 50]         # Figure 13
  pretrain_pairs: [500, 1000, 5000]  # the learning regime (beyond the paper)
