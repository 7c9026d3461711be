# quick_uncalibrated with thresholds calibrated to a declared human-effort budget (pipeline/run/calibrate.py).
# Generated 2026-12-21 at commit fc40c3b by: fleetpipe calibrate configs/quick_uncalibrated.yaml --write-to configs/quick.yaml
# Budget 'table3' (effort per 10,000 steps and 5 humans, the paper's Table 3 on always: 100 S / RoHE - 1): allegro_hand/random 6,198, allegro_hand/fd 24,868, allegro_hand/fe 20,155, allegro_hand/ft 24,783, allegro_hand/n_fd 24,868, allegro_hand/n_asa 31,255, allegro_hand/asa 34,056.
# Calibration runs: steps per task {'allegro_hand': 1250} (longest t_W + 1000 unless set), seeds [0], network always, tolerance 10%, at most 8 bisection rounds.
# task / policy: parameter paper -> sweep -> calibrated; effort reached / target
#   allegro_hand / random: budget 3000 -> 3000 -> 343.877; effort 286 / 310
#   allegro_hand / fd: u_thresh 0.15 -> 0.15 -> 0.0849479; r_thresh 0.5 -> 0.5 -> 0.28316; effort 1,048 / 1,243 (not within 10% after 8 rounds)
#   allegro_hand / fe: u_thresh 0.15 -> 0.15 -> 0.0100044; effort 1,049 / 1,008
#   allegro_hand / ft: thresh 3.25 -> 3.25 -> 1.84375; effort 1,059 / 1,239 (not within 10% after 8 rounds)
#   allegro_hand / n_fd: u_thresh 0.15 -> 0.15 -> 0.15; r_thresh 0.5 -> 0.5 -> 0.5; effort 2,500 / 1,243 (budget below the least effort reached (2500 at the highest thresholds))
#   allegro_hand / n_asa: u_thresh 0.53 -> 0.53 -> 1.16221; r_thresh 0.12 -> 0.12 -> 0.263143; threshold 0.04 -> 0.04 -> 0.0877143; effort 1,855 / 1,563 (not within 10% after 8 rounds)
#   allegro_hand / asa: u_thresh 0.53 -> 0.53 -> 1.16221; r_thresh 0.12 -> 0.12 -> 0.263143; threshold 0.04 -> 0.04 -> 0.0877143; effort 1,855 / 1,703
extends: quick_uncalibrated
name: quick
description: quick_uncalibrated, thresholds calibrated to the 'table3' effort budget
overrides:
- match:
    task: allegro_hand
    policy: random
  set:
    policy_params:
      budget: 343.877
- match:
    task: allegro_hand
    policy: fd
  set:
    policy_params:
      u_thresh: 0.0849479
      r_thresh: 0.28316
- match:
    task: allegro_hand
    policy: fe
  set:
    policy_params:
      u_thresh: 0.0100044
- match:
    task: allegro_hand
    policy: ft
  set:
    policy_params:
      thresh: 1.84375
- match:
    task: allegro_hand
    policy: n_fd
  set:
    policy_params:
      u_thresh: 0.15
      r_thresh: 0.5
- match:
    task: allegro_hand
    policy: n_asa
  set:
    policy_params:
      u_thresh: 1.16221
      r_thresh: 0.263143
      threshold: 0.0877143
- match:
    task: allegro_hand
    policy: asa
  set:
    policy_params:
      u_thresh: 1.16221
      r_thresh: 0.263143
      threshold: 0.0877143
