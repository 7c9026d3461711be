# Fleet scale (beyond the paper, which stops at N = 100 robots and H = 5 humans): does ASA
# still pay when the fleet grows? The `scale` stage's value N sets n_robots = N and
# n_humans = N / 20 (the paper's 20 robots per human): N = 100, 1,000 and 10,000 with H = 5,
# 50 and 500 (rules.md#ablations). ASA, n-ASA, FD and Random on `always` and `mixed_scarce`
# (mixed_scarce draws exactly round(0.7 N) robots at p = 0.9 for any N, so it holds at
# N = 10,000), 3 seeds: 3 x 4 x 2 x 3 = 72 jobs. The paper's t_T = t_R = t_B = 5
# (rules.md#defaults) and its learner sized for the fleet (below); T = 2,000 steps, so the
# largest job is 20M robot-steps.
# Task: ball_balance alone, the cheapest for the GPU: the smallest observation and action
# (24 and 3) of the four tasks, so the smallest learner inputs and outputs, and the cheapest
# physics (one ball on a three-legged table); the only task measured in GPU packs
# (docs/benchmarks.md, "Packed jobs": about 110k robot-steps/s steady on an H100 with
# MuJoCo C physics, 2026-12-16). Physics on MuJoCo Warp and the learners on CUDA, as
# configs/paper_gpu.yaml. The thresholds are the paper's (configs/policies/ball_balance.yaml,
# as configs/paper.yaml): they are levels of per-robot signals, the same at any N. Two
# hyperparameters are counted over the run and are scaled to T = 2,000 (overrides below).
# Needs a GPU; not run yet. Its largest fleet was only smoke-tested on the CPU (2026-12-21,
# commit f3949f1): one 5-step job of each policy at N = 10,000, H = 500 on mixed_scarce with
# a tiny learner ran to its end (4-14 s on one thread; Random kept all 500 humans busy).
# The learner is sized for each fleet by the stage (rules.md#learner-fleet-scale,
# workers/learner_sizing.py fleet_learner): replay = N x T transitions (the whole run),
# event rings grown by the same factor, batch = 512 x H / 5 per member and critic step
# (pretraining kept at 512), 2 iterations per step; at N = 100 the paper's learner,
# unchanged. Learner memory per job (the dry-run prints it on each job's line):
#   N = 100:    batch 512,    replay 1e6 (cut to the run's 220,000): total 107 MB
#   N = 1,000:  batch 5,120,  replay 2e6,  event rings 2e5: total 545 MB
#   N = 10,000: batch 51,200, replay 2e7,  event rings 2e6: 4.32 GB replay + 0.86 GB event
#               rings + 0.16 GB human dataset + 7 MB networks = 5.35 GB (peak ~8.2 GB
#               with the update's working set, an estimate): about a tenth of an 80 GB GPU.
# On the 2-core CPU (one thread, commit 01b3b47) an N = 10,000 step took 0.65 s before the
# learner's gate opens and 13 s after, 12.3 s of it the update (docs/benchmarks.md, "A job
# at N = 10,000"); the GPU timing is still to be measured.
# The figure and table: figures/fleet_scale.png, tables/scale.md
# (RoHE, cumulative success and human effort against N, per policy and network), and claim
# (e) in tables/claims.md (ASA's RoHE above FD's at every N).
# Run: fleetpipe sweep configs/scale.yaml --stage scale   (CPU-sized: configs/quick_scale.yaml)
name: scale
description: "Fleet scale: N = 100, 1,000, 10,000 robots with H = N / 20 humans, ball_balance"
defaults:
  n_robots: 100       # the stage sets both: n_robots = N, n_humans = N / 20
  n_humans: 5
  steps: 2000
  t_T: 5
  t_R: 5
  t_B: 5
  backend: gpu
  device: cuda
grid:
  tasks: [ball_balance]
  networks: [always, mixed_scarce]
  policies: [random, fd, n_asa, asa]
  seeds: [0, 1, 2]
overrides:
  # The warm-up t_W (ball_balance 1750 of the paper's 10,000 steps) at the same share of a
  # 2,000-step run, as configs/quick_ball_balance.yaml scales it to 1,000 steps.
  - match: {policy: [fd, n_asa, asa]}
    set: {policy_params: {t_W: 350}}
  # Random's budget (human-steps over the run; mean busy humans = budget / T, clipped to H)
  # is 50,000 for ball_balance: at T = 10,000 and H = 5 every human is busy. Kept so at
  # every N: 500 x 2,000 keeps all H humans busy up to H = 500 (else Random would keep 25
  # busy at every N, 5% of the humans at N = 10,000).
  - match: {policy: random}
    set: {policy_params: {budget: 1000000}}
stages:
  scale: [100, 1000, 10000]
