#!/usr/bin/env bash
# The checks that decide the GPU's default precision, in about 20 minutes on one GPU machine:
#   bash pipeline/bench/gpu_precision_check.sh RESULTS_DIR
# Run from the repository root, detached (setsid nohup ... &), with `fleetpipe`, mujoco,
# warp-lang and mujoco-warp importable (pytest for the first step). In order:
#   1. the CUDA checks: the planned update and forward as CUDA graphs compute what they
#      compute kernel by kernel (check.log);
#   2. the update alone at K = 96, 128 (ball_balance's sizes) and K = 90 (humanoid's): with
#      OLD_CODE (`bash pipeline/bench/old_code.sh 4d0e3f2 DIR`) its float32 update first,
#      then this checkout's in float32, TF32 and bfloat16 with the graphs (learner_*.jsonl);
#   3. every task's packs as `--pack auto` plans them (four at once, MuJoCo Warp), every job
#      training from its first step, in PRECISION (default bfloat16; packs_TASK.json), and
#      the grid projected from them (grid.json);
#   4. learning quality in TF32 and bfloat16 against float32 on every task (`bench
#      precision`, quality.jsonl, streamed);
#   5. if the lease lasts: ball_balance's packs as in 3 in TF32, the same run's other
#      precision (packs_ball_balance_tf32.json).
# RESULTS_DIR/progress.log gets a line as each part starts and ends.
set -u
shopt -s nullglob  # a pattern that matches nothing is no file, not itself
R=${1:?usage: gpu_precision_check.sh RESULTS_DIR}; mkdir -p "$R"
log() { echo "$(date -u +%FT%T) $*" >> "$R/progress.log"; }
. "$(dirname "$0")/gpu_preflight.sh"
begin_results "$R/gpu_util.csv" 5
P=${PRECISION:-bfloat16}
S=${STEPS:-300}
run() {  # NAME TIMEOUT_S ARGS...: one fleetpipe command, stdout to NAME, stderr to NAME.log
  local name=$1 limit=$2; shift 2
  log "$name start"
  timeout "$limit" fleetpipe "$@" > "$R/$name" 2> "$R/$name.log"
  log "$name rc=$?"
}
log "check start"
timeout 150 python3 -m pytest -q -p no:cacheprovider tests/test_update_graph.py \
  tests/test_pack.py -k "cuda" > "$R/check.log" 2>&1
log "check rc=$?"
if [ -n "${OLD_CODE:-}" ]; then
  log "learner_old start"
  (cd "$OLD_CODE" && PYTHONPATH="$OLD_CODE:${PYTHONPATH:-}" timeout 120 python3 -m \
    pipeline.cli bench learner --jobs 96,128 --device cuda --obs 24 --act 3 \
    --precision float32 --json > "$R/learner_bb_old.jsonl" 2> "$R/learner_bb_old.log")
  log "learner_old rc=$?"
fi
run learner_bb.jsonl 150 bench learner --jobs 96,128 --device cuda --obs 24 --act 3 \
  --precision float32,tf32,bfloat16 --graphs on --json
run learner_humanoid.jsonl 100 bench learner --jobs 90 --device cuda --obs 108 --act 21 \
  --precision float32,tf32,bfloat16 --graphs on --json
B=(bench sweep --config paper --steps "$S" --device cuda --threads "$(nproc)" --packs auto
   --backend gpu --open-gate --gpu-sharing turns)  # as measured on 2026-12-25
for task in ball_balance humanoid anymal allegro_hand; do
  run "packs_$task.log.txt" 300 "${B[@]}" --task "$task" --precision "$P" \
    --out "$R/packs_$task.json"
done
packs=(); for f in "$R"/packs_*.json; do [[ "$f" == *_tf32.json ]] || packs+=("$f"); done
python3 -m pipeline.bench.project_files paper_gpu "${packs[@]}" > "$R/grid.json" \
  2> "$R/grid.log"
log "grid rc=$?"
run quality.jsonl 480 bench precision --task all --device cuda --precision tf32,bfloat16 \
  --seeds 0,1 --json
run packs_ball_balance_tf32.log.txt 200 "${B[@]}" --task ball_balance --precision tf32 \
  --out "$R/packs_ball_balance_tf32.json"
log "done"
