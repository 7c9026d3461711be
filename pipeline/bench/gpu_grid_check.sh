#!/usr/bin/env bash
# The checks of the grid's speed that fit in about 25 minutes on one GPU machine, in order:
#   bash pipeline/bench/gpu_grid_check.sh RESULTS_DIR
# Run from the repository root, detached (setsid nohup ... &), with `fleetpipe`, ray,
# mujoco, warp-lang and mujoco-warp importable.
#   1. the update as one CUDA graph (step G of gpu_measurements.sh; RESULTS_DIR/graphs):
#      that it computes what the kernel-by-kernel update computes, the update alone with
#      and without it, every task's packs with it (four at once as `--pack auto` plans
#      them, and one pack of all its jobs) at a whole run's training load, and the grid
#      projected from each task's faster shape (graphs/G_grid.json); with OLD_CODE (a
#      checkout of the update before, see gpu_measurements.sh F), its float32 update first;
#      then ball_balance's and humanoid's packs at once under CUDA's Multi-Process Service
#      (step M);
#   2. ball_balance's 105 jobs for real on MuJoCo Warp, after their projection from a
#      PROJECT_STEPS-step bench (default 300) of the packs `--pack auto` runs, every job
#      training from its first step (gpu_task_run.sh; RESULTS_DIR/task): the projection
#      against the run's wall time;
#   3. learning quality in TF32 and bfloat16 against float32 on every task (step Q of
#      gpu_measurements.sh; RESULTS_DIR/quality);
#   4. if the lease lasts: every task's packs, four at once as `--pack auto` runs them on
#      Warp (step O, STEPS steps, default 300; RESULTS_DIR/packs), then ball_balance's ASA
#      job at paper scale in each precision (step QJ).
# RESULTS_DIR/progress.log gets a line as each part starts and ends.
set -u
R=${1:?usage: gpu_grid_check.sh RESULTS_DIR}; mkdir -p "$R"
here=$(dirname "$0")
log() { echo "$(date -u +%FT%T) $*" >> "$R/progress.log"; }
log "graphs start"
ONLY="G M" STEPS=${STEPS:-300} bash "$here/gpu_measurements.sh" "$R/graphs"
log "graphs rc=$?"
log "task run start"
PROJECT_STEPS=${PROJECT_STEPS:-300} BACKEND=gpu bash "$here/gpu_task_run.sh" ball_balance "$R/task"
log "task run rc=$?"
log "quality start"
ONLY="Q" bash "$here/gpu_measurements.sh" "$R/quality"
log "quality rc=$?"
log "packs start"
ONLY="O" STEPS=${STEPS:-300} bash "$here/gpu_measurements.sh" "$R/packs"
log "packs rc=$?"
log "quality jobs start"
ONLY="QJ" bash "$here/gpu_measurements.sh" "$R/quality"
log "quality jobs rc=$?"
log "done"
