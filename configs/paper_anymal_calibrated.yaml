# paper with thresholds calibrated to a declared human-effort budget (pipeline/run/calibrate.py).
# Generated 2026-12-21 at commit 6a75e47 by: fleetpipe calibrate paper --only task=anymal --out artifacts/calibration/paper --write-to configs/paper_anymal_calibrated.yaml
# Budget 'table3' (effort per 10,000 steps and 5 humans, the paper's Table 3 on always: 100 S / RoHE - 1): anymal/random 7,338, anymal/fd 6,057, anymal/fe 4,530, anymal/n_fd 6,057, anymal/n_asa 6,550, anymal/asa 7,066.
# Calibration runs: steps per task {'anymal': 2000} (longest t_W + 1000 unless set), seeds [0], network always, tolerance 10%, at most 8 bisection rounds.
# task / policy: parameter paper -> sweep -> calibrated; effort reached / target, cumulative success there
#   anymal / random: budget 4000 -> 4000 -> 4000; effort 1,439 / 1,468, success 0
#   anymal / fd: u_thresh 0.05 -> 0.05 -> 0.05; r_thresh 0.5 -> 0.5 -> 0.5; effort 1,118 / 1,211, success 0
#   anymal / fe: u_thresh 0.05 -> 0.05 -> 0.106714; effort 883 / 906, success 0 (effort not monotone in the thresholds: 10,000 at x = -10, 1,035 at x = 0, 1,068 at x = 0.625, 1,010 at x = 0.9375, 883 at x = 1.09375, 757 at x = 1.25, 645 at x = 2.5, 645 at x = 5, 645 at x = 10)
#   anymal / n_fd: u_thresh 0.05 -> 0.05 -> 0.05; r_thresh 0.5 -> 0.5 -> 0.5; effort 10,000 / 1,211, success 0 (budget below the least effort reached (10000 at x = -10))
#   anymal / n_asa: u_thresh 0.19 -> 0.19 -> 0.110554; r_thresh 0.49 -> 0.49 -> 0.285113; threshold 0.69 -> 0.69 -> 0.401485; effort 1,252 / 1,310, success 0
#   anymal / asa: u_thresh 0.19 -> 0.19 -> 0.104726; r_thresh 0.49 -> 0.49 -> 0.270084; threshold 0.69 -> 0.69 -> 0.380322; effort 1,460 / 1,413, success 0
extends: paper
name: paper_anymal_calibrated
description: paper, thresholds calibrated to the 'table3' effort budget
overrides:
- match:
    task: anymal
    policy: fe
  set:
    policy_params:
      u_thresh: 0.106714
- match:
    task: anymal
    policy: n_asa
  set:
    policy_params:
      u_thresh: 0.110554
      r_thresh: 0.285113
      threshold: 0.401485
- match:
    task: anymal
    policy: asa
  set:
    policy_params:
      u_thresh: 0.104726
      r_thresh: 0.270084
      threshold: 0.380322
