# Ablations (SPEC section 1, paper Figures 11-13): ASA on the `always` network, 3 seeds,
# every task; each stage varies one parameter, the others stay at their defaults.
# 5 values x 4 tasks x 3 seeds = 60 jobs per stage. The stages share their default cell
# (n_humans 5, t_T 5, t_R 5), which runs once: 156 distinct jobs in all.
# Run one stage: fleetpipe sweep configs/ablations.yaml --stage n_human|t_T|t_R
name: ablations
description: "ASA ablations over the number of humans, t_T and t_R"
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
