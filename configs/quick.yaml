# The first sweep to run (README): every policy on the task that exists so far, two
# networks, two seeds: 1 x 2 x 7 x 2 = 28 small jobs, <= 10 minutes on a 2-core machine.
# N and T are scaled down from the paper's 100 robots / 10,000 steps to fit that budget.
name: quick
description: "Small end-to-end sweep: ball_balance, all seven policies, two networks"
defaults:
  n_robots: 20
  n_humans: 2
  steps: 1500
  t_T: 5
  t_R: 5
  t_B: 5
  backend: cpu
  device: cpu
grid:
  tasks: [ball_balance]
  networks: [always, mixed_scarce]
  policies: [random, fd, fe, ft, n_fd, n_asa, asa]
  seeds: [0, 1]
