# quick_ball_balance (then named quick) with thresholds calibrated to a declared human-effort budget (pipeline/run/calibrate.py).
# Generated 2026-12-16 at commit 5855ce8 by: fleetpipe calibrate configs/quick.yaml (now quick_ball_balance.yaml) --steps 500 --seeds 0 --budget paper --max-rounds 5
# Budget 'paper' per 10,000 steps and 5 humans: ball_balance 20,079.
# Calibration runs: 500 steps, seeds [0], network always, tolerance 10%, at most 5 bisection rounds.
# task / policy: parameter paper -> sweep -> calibrated; effort reached / target
#   ball_balance / random: budget 50000 -> 50000 -> 803.165 (set from the budget (no search))
#   ball_balance / fd: u_thresh 0.738 -> 0.0003 -> 0.0003; r_thresh 0.5 -> 0.5 -> 0.5; effort 403 / 402
#   ball_balance / fe: u_thresh 0.738 -> 0.0003 -> 0.0003; effort 428 / 402
#   ball_balance / ft: thresh 0.15 -> 0.15 -> -0.0375; effort 392 / 402
#   ball_balance / n_fd: u_thresh 0.738 -> 0.0003 -> 0.0003; r_thresh 0.5 -> 0.5 -> 0.5; effort 1,000 / 402 (budget below the least effort reached (1000 at the highest thresholds))
#   ball_balance / n_asa: u_thresh 0.47 -> 0.0003 -> 2.76905e-05; r_thresh 0.21 -> 0.5 -> 0.0461508; threshold 0.51 -> 0.01 -> 0.000923016; effort 419 / 402
#   ball_balance / asa: u_thresh 0.47 -> 0.0003 -> 2.76905e-05; r_thresh 0.21 -> 0.5 -> 0.0461508; threshold 0.51 -> 0.01 -> 0.000923016; effort 419 / 402
extends: quick_ball_balance
name: quick_effort
description: quick, thresholds calibrated to the 'paper' effort budget
overrides:
- match:
    task: ball_balance
    policy: random
  set:
    policy_params:
      budget: 803.165
- match:
    task: ball_balance
    policy: fd
  set:
    policy_params:
      u_thresh: 0.0003
      r_thresh: 0.5
- match:
    task: ball_balance
    policy: fe
  set:
    policy_params:
      u_thresh: 0.0003
- match:
    task: ball_balance
    policy: ft
  set:
    policy_params:
      thresh: -0.0375
- match:
    task: ball_balance
    policy: n_fd
  set:
    policy_params:
      u_thresh: 0.0003
      r_thresh: 0.5
- match:
    task: ball_balance
    policy: n_asa
  set:
    policy_params:
      u_thresh: 2.76905e-05
      r_thresh: 0.0461508
      threshold: 0.000923016
- match:
    task: ball_balance
    policy: asa
  set:
    policy_params:
      u_thresh: 2.76905e-05
      r_thresh: 0.0461508
      threshold: 0.000923016
