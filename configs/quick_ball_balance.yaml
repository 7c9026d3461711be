# The quick sweep on ball_balance, the first task built: every policy, two networks, two
# seeds: 1 x 2 x 7 x 2 = 28 small jobs, about 11 minutes on a 2-core laptop. Success is
# saturated on this task (the robots alone succeed as often as the expert), so its RoHE
# ranks policies by how rarely they call a human; configs/quick.yaml is the first sweep to
# run. This one stays as the base of the ball_balance quick stages (quick_effort,
# quick_ablations, quick_changing, learning).
# Scaled down from the paper (100 robots, 5 humans, 10,000 steps, the learner of
# rules.md#learner) to fit that budget; the warm-up t_W is scaled with T
# (rules.md#policy-hyperparameters, Table 2: 1750 of 10,000 steps).
name: quick_ball_balance
description: "Small end-to-end sweep on ball_balance (saturated success): all seven policies, two networks"
defaults:
  n_robots: 20
  n_humans: 2
  steps: 1000
  t_T: 5
  t_R: 5
  t_B: 5
  backend: cpu
  device: cpu
  learner:
    batch: 256          # rules.md#learner-gate: 512
    pretrain_steps: 200 # rules.md#learner-pretraining: 1000
grid:
  tasks: [ball_balance]
  networks: [always, mixed_scarce]
  policies: [random, fd, fe, ft, n_fd, n_asa, asa]
  seeds: [0, 1]
overrides:
  # Thresholds scaled to our signals. The paper's (configs/policies/ball_balance.yaml) were
  # tuned for Isaac Gym. Measured on this sweep's jobs (`fleetpipe job --task ball_balance
  # --network always --policy fd --robots 20 --humans 2 --steps 1000 --overrides
  # '{"learner": {"batch": 256, "pretrain_steps": 200}}' --out DIR --signals`): the
  # ensemble's normalised uncertainty has quantiles 50/90/99% = 0.0001/0.0003/0.0024 (max
  # 0.06), so FD's u_thresh 0.738 and ASA's 0.47 are never passed. Here: u_thresh at the 90%
  # quantile, risk counted only above 0.5, ASA's marginal-gain threshold scaled down with U
  # (gains are sums of S x U over robots). The risk threshold was set when the safety
  # critic was not pretrained (risk 0.24/0.50/0.52). With its pretraining (the default
  # since commit 76b2f5b), the fd job of this sweep measures risk 0.023/0.031/0.059 (max
  # 0.36; commit dff61f8, 2026-12-16). So r_thresh 0.5 is never passed and these jobs
  # allocate on uncertainty alone. `fleetpipe calibrate configs/quick_ball_balance.yaml` sets the
  # thresholds to an effort budget instead (docs/reporting.md).
  - match: {policy: [fd, n_fd]}
    set: {policy_params: {t_W: 175, u_thresh: 0.0003, r_thresh: 0.5}}
  - match: {policy: fe}
    set: {policy_params: {u_thresh: 0.0003}}
  - match: {policy: [n_asa, asa]}
    set: {policy_params: {t_W: 175, u_thresh: 0.0003, r_thresh: 0.5, threshold: 0.01}}
