# The paper's grid (rules.md#paper-grid): 4 tasks x 5 networks x 7 policies x 3 seeds, FT only on
# the goal-conditioned tasks (allegro_hand, ball_balance): 4*5*6*3 + 2*5*3 = 390 jobs.
# Run: fleetpipe sweep configs/paper.yaml   (stop with Ctrl-C or kill; rerun to resume)
name: paper
description: "Fleet supervisor allocation, Tables 1 and 3 and Figures 3-10 of the paper"
defaults:             # rules.md#defaults; times in fleet steps
  n_robots: 100
  n_humans: 5
  steps: 10000
  t_T: 5              # minimum intervention time
  t_R: 5              # hard-reset time
  t_B: 5              # failed-connection penalty
  backend: cpu
  device: cpu
grid:
  tasks: [ball_balance, humanoid, anymal, allegro_hand]
  networks: [always, mixed_scarce, changing_scarce, ookla, 5g]
  policies: [random, fd, fe, ft, n_fd, n_asa, asa]
  seeds: [0, 1, 2]
skip_ft_without_goals: true   # FT needs a goal critic: dropped for humanoid and anymal
# The learning regime (rules.md#learner-pretraining, #departures): anymal and allegro_hand
# pretrain on 1000 expert pairs (20 worlds x 50 steps) instead of the paper's 5000, which
# leave their robot policies too close to the expert (anymal success 0.56 vs 0.98,
# allegro_hand 5.2 vs 9.2 goals per episode); with 1000 pairs: 0.28 and 3.28 (seed 0,
# 50 episodes; artifacts/experts/<task>.md). humanoid (0.00 at 5000) and ball_balance
# (saturated, as in the paper) keep 5000. The paper's setup: configs/paper_5000_pairs.yaml.
overrides:
  - match: {task: [anymal, allegro_hand]}
    set: {learner: {pretrain_pairs: 1000}}
# Per-task policy hyperparameters: configs/policies/<task>.yaml (read by each job).
