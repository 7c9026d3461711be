# The quick sweep's setup before calibration (configs/quick.yaml extends it with calibrated
# thresholds): allegro_hand, in the paper's regime at small scale. Every policy, two
# networks, two seeds: 1 x 2 x 7 x 2 = 28 small jobs.
#
# Regime: the robots alone are far below their supervisor. With this sweep's learner (1000
# expert pairs, 200 BC steps, 64-wide networks) a fleet of 20 robots with no human reaches 2
# goals in 1000 steps; with 2 humans always at work (Random, budget = H x T) it reaches 175,
# because the robots learn from what the humans show them (commit 87d1201, 2026-12-21:
# `fleetpipe job --task allegro_hand --network always --policy random --robots 20 --humans
# 0|2 --steps 1000 --overrides '{"learner": {...this file's learner...}}'`). So which robots
# the humans help changes success, not only effort.
#
# Scaled down from the paper (100 robots, 5 humans, 10,000 steps, the learner of
# rules.md#learner) to fit about 10 minutes on 2 cores: 20 robots, 2 humans, 1,000 steps,
# networks 64 wide (rules.md#learner: 256), 200 BC and 500 critic pretraining steps
# (1000 and 5000). The warm-ups t_W are scaled with T (the task's Table 2 values / 10).
# The paper's thresholds were tuned for Isaac Gym's signals; `fleetpipe calibrate
# configs/quick_uncalibrated.yaml --write-to configs/quick.yaml` sets them to the human
# effort the paper's Table 3 implies per policy (docs/reporting.md).
name: quick_uncalibrated
description: "Small end-to-end sweep in the paper's regime: allegro_hand, all seven policies, two networks (thresholds as the paper's)"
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
    pretrain_pairs: 1000        # rules.md#learner-pretraining: 5000 (paper.yaml: 1000 here)
    pretrain_steps: 200         # 1000
    critic_pretrain_steps: 500  # allegro_hand: 5000
    hidden: 64                  # 256
    critic_hidden: 64           # 256
    batch: 128                  # 512
grid:
  tasks: [allegro_hand]
  networks: [always, mixed_scarce]
  policies: [random, fd, fe, ft, n_fd, n_asa, asa]
  seeds: [0, 1]
overrides:
  - match: {policy: [fd, n_fd]}
    set: {policy_params: {t_W: 250}}
  - match: {policy: [n_asa, asa]}
    set: {policy_params: {t_W: 125}}
