# The ablation stages (claims (c) and (d); paper Figures 11-13) at the quick sweep's scale:
# ASA on `always`, ball_balance, 20 robots, 1,000 steps, 3 seeds, with the learner and the
# calibrated thresholds of configs/quick_effort.yaml; about 20 minutes on a 2-core laptop.
# The paper-scale stages are configs/ablations.yaml (100 robots x 10,000 steps, 4 tasks).
# Values scaled to 20 robots and 1,000 steps from the paper's (humans 1-50 of 100 robots;
# t_T up to 500 and t_R up to 50 of 10,000 steps). The default cell (2 humans, t_T = t_R =
# 5) is shared by the stages and runs once: 3 seeds x (4 + 3 + 3) values = 30 jobs.
# Run all stages: fleetpipe sweep configs/quick_ablations.yaml (or --stage n_human|t_T|t_R)
extends: quick_effort
name: quick_ablations
description: "ASA ablations at quick scale: number of humans, t_T, t_R"
grid:
  tasks: [ball_balance]
  networks: [always]
  policies: [asa]
  seeds: [0, 1, 2]
stages:
  n_human: [1, 2, 4, 8]
  t_T: [1, 5, 25, 100]
  t_R: [1, 5, 10, 25]
