# Claim (b), ASA beats n-ASA under time-varying links (paper section 5), at the quick
# sweep's scale: ball_balance on changing_scarce, 20 robots, 1,000 steps, 10 seeds, the
# learner and calibrated thresholds of configs/quick_effort.yaml: 20 jobs, about 20 minutes on
# a 2-core laptop. The paper-scale test is the changing_scarce cells of configs/paper.yaml.
extends: quick_effort
name: quick_changing
description: "ASA vs n-ASA on changing_scarce at quick scale"
grid:
  tasks: [ball_balance]
  networks: [changing_scarce]
  policies: [n_asa, asa]
  seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
