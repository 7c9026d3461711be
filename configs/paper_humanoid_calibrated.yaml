# paper with thresholds calibrated to a declared human-effort budget (pipeline/run/calibrate.py).
# Generated 2026-12-21 at commit b717613 by: fleetpipe calibrate paper --only task=humanoid --write-to configs/paper_humanoid_calibrated.yaml
# Budget 'table3' (effort per 10,000 steps and 5 humans, the paper's Table 3 on always: 100 S / RoHE - 1): humanoid/random 16,699, humanoid/fd 22,003, humanoid/fe 28,525, humanoid/n_fd 22,003, humanoid/n_asa 22,672, humanoid/asa 23,245.
# Calibration runs: steps per task {'humanoid': 3500} (longest t_W + 1000 unless set), seeds [0], network always, tolerance 10%, at most 8 bisection rounds.
# task / policy: parameter paper -> sweep -> calibrated; effort reached / target, cumulative success there
#   humanoid / random: budget 20000 -> 20000 -> 14451.8; effort 5,867 / 5,845, success 0 (RoHE printed to two decimals: E uncertain by +-50%)
#   humanoid / fd: u_thresh 0.05 -> 0.05 -> 51.2; r_thresh 0.5 -> 0.5 -> 1; effort 9,543 / 7,701, success 0 (budget below the least effort reached (9543 at x = 10))
#   humanoid / fe: u_thresh 0.05 -> 0.05 -> 0.00573128; effort 10,295 / 9,984, success 298 (effort not monotone in the thresholds: 17,500 at x = -10, 17,500 at x = -5, 13,799 at x = -3.75, 10,295 at x = -3.125, 6,691 at x = -2.5, 7,670 at x = 0, 13,033 at x = 10)
#   humanoid / n_fd: u_thresh 0.05 -> 0.05 -> 0.05; r_thresh 0.5 -> 0.5 -> 0.5; effort 17,500 / 7,701, success 240 (budget below the least effort reached (17500 at x = -10))
#   humanoid / n_asa: u_thresh 0.18 -> 0.18 -> 0.20059; r_thresh 0.2 -> 0.2 -> 0.222877; threshold 0.23 -> 0.23 -> 0.256309; effort 8,593 / 7,935, success 270 (effort not monotone in the thresholds: 17,500 at x = -10, 9,544 at x = 0, 8,593 at x = 0.15625, 4,083 at x = 0.3125, 4,984 at x = 0.625, 6,235 at x = 1.25, 3,855 at x = 2.5, 3,855 at x = 5, 3,855 at x = 10)
#   humanoid / asa: u_thresh 0.18 -> 0.18 -> 0.20059; r_thresh 0.2 -> 0.2 -> 0.222877; threshold 0.23 -> 0.23 -> 0.256309; effort 8,593 / 8,136, success 270 (effort not monotone in the thresholds: 17,500 at x = -10, 9,544 at x = 0, 8,593 at x = 0.15625, 4,083 at x = 0.3125, 4,984 at x = 0.625, 6,235 at x = 1.25, 3,855 at x = 2.5, 3,855 at x = 5, 3,855 at x = 10)
extends: paper
name: paper_humanoid_calibrated
description: paper, thresholds calibrated to the 'table3' effort budget
overrides:
- match:
    task: humanoid
    policy: random
  set:
    policy_params:
      budget: 14451.8
- match:
    task: humanoid
    policy: fd
  set:
    policy_params:
      u_thresh: 51.2
      r_thresh: 1.0
- match:
    task: humanoid
    policy: fe
  set:
    policy_params:
      u_thresh: 0.00573128
- match:
    task: humanoid
    policy: n_asa
  set:
    policy_params:
      u_thresh: 0.20059
      r_thresh: 0.222877
      threshold: 0.256309
- match:
    task: humanoid
    policy: asa
  set:
    policy_params:
      u_thresh: 0.20059
      r_thresh: 0.222877
      threshold: 0.256309
