#!/usr/bin/env bash
# The GPU machine's measurement sequence for the packed grid, most decision-relevant first:
#   bash pipeline/bench/gpu_measurements.sh RESULTS_DIR
# Run from the repository root with `fleetpipe` on PATH (mujoco, warp-lang and mujoco-warp
# installed). Every step writes its JSON (fleetpipe bench sweep --out) as it measures, and
# one line to RESULTS_DIR/progress.log when it ends, so a run cut short keeps what it has.
#   A  ball_balance, K = 128, MuJoCo C physics, CUDA learner in float32, allocation in the
#      pack's process and on 8 workers, side by side;
#   B  the same pack with TF32 matmuls (torch.backends.cuda.matmul.allow_tf32);
#   C  humanoid, anymal, allegro_hand packs of 96 on MuJoCo C: the grid's projection from
#      each task's own rate;
#   D  all four tasks' packs of 96 on MuJoCo Warp (the first Warp call compiles ~40 s);
#   E  humanoid on Warp with TF32.
# GPU utilisation and memory are sampled every 5 s into RESULTS_DIR/gpu_util.csv.
set -u
R=${1:?usage: gpu_measurements.sh RESULTS_DIR}; mkdir -p "$R"
log() { echo "$(date -u +%FT%T) $*" >> "$R/progress.log"; }
( while true; do nvidia-smi --query-gpu=timestamp,utilization.gpu,memory.used \
    --format=csv,noheader >> "$R/gpu_util.csv"; sleep 5; done ) &
sampler=$!
trap 'kill $sampler 2>/dev/null' EXIT
tf32() {  # fleetpipe with TF32 matmuls enabled process-wide
  python3 -c "import sys, torch; torch.backends.cuda.matmul.allow_tf32 = True; \
torch.backends.cudnn.allow_tf32 = True; sys.argv = ['fleetpipe'] + sys.argv[1:]; \
from pipeline.cli import app; app()" "$@"
}
B="bench sweep --config paper --steps 260 --device cuda --threads $(nproc)"
log "commit $(git rev-parse --short HEAD 2>/dev/null || echo unknown); $(nvidia-smi --query-gpu=name --format=csv,noheader)"
log "A start"; timeout 300 fleetpipe $B --task ball_balance --packs 128 --backend cpu \
  --allocation-workers 0,8 --out "$R/A_ball_balance_fp32.json" > "$R/A.log" 2>&1; log "A rc=$?"
log "B start"; timeout 200 tf32 $B --task ball_balance --packs 128 --backend cpu \
  --out "$R/B_ball_balance_tf32.json" > "$R/B.log" 2>&1; log "B rc=$?"
for t in humanoid anymal allegro_hand; do
  log "C $t start"; timeout 420 fleetpipe $B --task $t --packs 96 --backend cpu \
    --out "$R/C_${t}_cpu.json" > "$R/C_$t.log" 2>&1; log "C $t rc=$?"
done
# WAIT_FOR_WARP_S: seconds to wait for warp to become importable (installed meanwhile).
for _ in $(seq 1 $(( ${WAIT_FOR_WARP_S:-0} / 5 ))); do
  python3 -c "import warp" 2>/dev/null && break; sleep 5
done
for t in ball_balance humanoid anymal allegro_hand; do
  log "D $t start"; timeout 420 fleetpipe $B --task $t --packs 96 --backend gpu \
    --out "$R/D_${t}_gpu.json" > "$R/D_$t.log" 2>&1; log "D $t rc=$?"
done
log "E start"; timeout 300 tf32 $B --task humanoid --packs 96 --backend gpu \
  --out "$R/E_humanoid_tf32_gpu.json" > "$R/E.log" 2>&1; log "E rc=$?"
log "done"
