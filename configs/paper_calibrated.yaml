# The paper's grid (configs/paper.yaml) with the ball_balance thresholds set from our own
# signals instead of the paper's Isaac Gym values (rules.md#policy-hyperparameters:
# "re-tune on our tasks ... and record both"; the paper's stay in
# configs/policies/ball_balance.yaml).
# Measured at paper scale (`fleetpipe job --task ball_balance --network always --policy fd
# --robots 100 --humans 5 --steps 10000 --out DIR --signals`, 2026-12-12, commit 6727f51): the ensemble's
# normalised uncertainty has quantiles 50/90/99% = 0.00016/0.0005/0.0037 (max 0.10), the
# safety critic's risk 0.10/0.22/0.49; so the paper's u_thresh (0.738 FD, 0.47 ASA) is
# never reached and FD's r_thresh 0.5 by 0.75% of robot-steps. Here both thresholds sit at
# their 90% quantile (ASA's r_thresh 0.21 already does). ASA's marginal-gain threshold is
# not measured: it takes quick.yaml's 0.01 (gains are sums of S x U, and U shrank with u).
# This is a calibration, not a tuning by outcome: RoHE = 100 S / (1 + effort) rewards a
# policy that never calls a human, so an outcome-driven tuning needs another objective.
# Run: fleetpipe sweep configs/paper_calibrated.yaml
extends: paper
name: paper_calibrated
description: "The paper's grid, ball_balance thresholds at measured signal quantiles"
overrides:
  - match: {task: ball_balance, policy: [fd, n_fd]}
    set: {policy_params: {u_thresh: 0.0005, r_thresh: 0.22}}
  - match: {task: ball_balance, policy: fe}
    set: {policy_params: {u_thresh: 0.0005}}
  - match: {task: ball_balance, policy: [n_asa, asa]}
    set: {policy_params: {u_thresh: 0.0005, threshold: 0.01}}
