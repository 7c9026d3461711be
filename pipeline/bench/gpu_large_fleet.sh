#!/usr/bin/env bash
# The scale stage's largest cell on the GPU machine, timed part by part:
#   bash pipeline/bench/gpu_large_fleet.sh RESULTS_DIR
# Run from the repository root with `fleetpipe` on PATH (mujoco, warp-lang and mujoco-warp
# installed). ball_balance, N = 10,000 robots, H = 500 humans, MuJoCo Warp physics and the
# learner on CUDA, with the learner the scale stage sizes for that fleet
# (docs/rules.md#learner-fleet-scale: batch 51,200, replay 2 x 10^7, event rings 2 x 10^6,
# pretraining at batch 512):
#   random  STEPS_RANDOM steps (default 300): all 500 humans busy, so the learner's gate
#           (more than 51,200 human samples) opens at about step 103 and the rest train;
#   asa     STEPS_ASA steps (default 500), the stage's t_W = 350: past the warm-up, so the
#           allocation is ASA's own at N = 10,000;
#   the update alone at the stage's batch (`bench learner --jobs 1 --batch 51200`).
# Each job's summary.json (timing_s: seconds per part) and the GPU's peak memory
# (nvidia-smi every 2 s into gpu_mem.csv) land in RESULTS_DIR as they come; one line per
# step ends in RESULTS_DIR/progress.log.
set -u
R=${1:?usage: gpu_large_fleet.sh RESULTS_DIR}; mkdir -p "$R"
log() { echo "$(date -u +%FT%T) $*" >> "$R/progress.log"; }
. "$(dirname "$0")/gpu_preflight.sh"
begin_results "$R/gpu_mem.csv" 2
LEARNER='"learner": {"replay_capacity": 20000000, "event_capacity": 2000000, "batch": 51200, "pretrain_batch": 512}'
job() {  # POLICY STEPS PARAMS_JSON
  log "$1 start"
  timeout 400 fleetpipe job --task ball_balance --network always --policy "$1" \
    --robots 10000 --humans 500 --steps "$2" --device cuda --backend gpu --threads "$(nproc)" \
    --out "/tmp/n10k_$1" --overrides "{$LEARNER, \"policy_params\": $3}" > "$R/$1.log" 2>&1
  log "$1 rc=$?"
  cp "/tmp/n10k_$1/summary.json" "$R/$1_summary.json" 2>/dev/null
}
job random "${STEPS_RANDOM:-300}" '{"budget": 1000000}'
job asa "${STEPS_ASA:-500}" '{"t_W": 350}'
log "update start"
timeout 150 fleetpipe bench learner --jobs 1 --batch 51200 --device cuda --obs 24 --act 3 \
  --precision float32,tf32 --repeat 5 --json > "$R/update.jsonl" 2> "$R/update.log"
log "update rc=$?"
log "done"
