#!/usr/bin/env bash
# How many packs at once one GPU runs best under CUDA's Multi-Process Service, in about 20
# minutes on one GPU machine:
#   bash pipeline/bench/gpu_concurrency_check.sh RESULTS_DIR
# Run from the repository root, detached (setsid nohup ... &), with `fleetpipe`, mujoco,
# warp-lang and mujoco-warp importable. Each task, the heaviest first, side by side in one
# run: its packs as `--pack auto` plans them (four at once) in turns (turns4_TASK.json) and
# under MPS (mps4_TASK.json), then its jobs cut into 8 and 16 packs run at once under MPS
# (mps8_TASK.json, mps16_TASK.json; the machine's cores shared out among them). Every
# bench: MuJoCo Warp, both CUDA graphs, every job training from its first step, the packs
# starting their steps together. Then the grid projected from each way (grid_WAY.json).
# First, physics alone in one process at all the task's jobs' worlds, by part, with the
# resets' forward on a spare Data and on all worlds, and each kernel's device time
# (physics_parts.jsonl). To fit one lease of 30 minutes (about 25 here), the turns and the
# parts are timed for the two heaviest tasks only: TURNS_TASKS and PARTS_TASKS (default
# "allegro_hand humanoid") name others.
# On an H100 (2026-12-25) four packs stepped 1.19x faster under MPS than in turns, and one
# process of physics alone at four packs' worlds ran slower than four packs' whole steps
# under MPS: the card runs more of MuJoCo Warp's small kernels at once than one process
# gives it. If MPS does not start here, the MPS benches are skipped (progress.log says why).
# PRECISION (default: bfloat16 but ball_balance in TF32, each task's faster precision on an
# H100 on 2026-12-25), STEPS (default 300), AT_ONCE (default "8 16"). RESULTS_DIR/
# progress.log gets a line as each part starts and ends.
set -u
shopt -s nullglob  # a pattern that matches nothing is no file, not itself
R=${1:?usage: gpu_concurrency_check.sh RESULTS_DIR}; mkdir -p "$R"
log() { echo "$(date -u +%FT%T) $*" >> "$R/progress.log"; }
. "$(dirname "$0")/gpu_preflight.sh"
begin_results "$R/gpu_util.csv" 5
S=${STEPS:-300}
TASKS="allegro_hand:105 humanoid:90 anymal:90 ball_balance:105"  # task:jobs, heaviest first
B=(bench sweep --config paper --steps "$S" --device cuda --threads "$(nproc)" --backend gpu
   --open-gate)
# The CUDA checks first: a reset's rows on the device, resets on the spare Data against a
# forward on all worlds, steps with the graphs off against replayed ones (`--kernels`).
log "check start"
timeout 200 python3 -m pytest -q -p no:cacheprovider tests/test_backend_gpu.py \
  tests/test_bench_kernels.py -k "cuda" > "$R/check.log" 2>&1
log "check rc=$?"
# Where physics alone spends its step in one process at all the task's jobs' worlds: the
# substeps' graph and the wait for it, the host copies, resets, task functions (`bench
# physics`); with the default resets, then 10 steps with the graphs off and each kernel's
# device time (`--kernels`: their sum against the replayed step says how busy the card is).
for t in $TASKS; do
  IFS=: read -r task jobs <<< "$t"
  [[ " ${PARTS_TASKS-allegro_hand humanoid} " == *" $task "* ]] || continue
  # resets' forward on a spare Data (the default), and on all worlds (the code before it)
  for spare in "" 0; do
    log "parts_$task${spare:+ reset-worlds $spare} start"
    if [ -n "$spare" ]; then way=(--reset-worlds "$spare"); else way=(--kernels 10); fi
    # Warp prints its kernel loads on stdout: only the JSON line goes to the file
    timeout 150 fleetpipe bench physics --backend gpu --task "$task" \
      --robots "$(( jobs * 100 ))" --steps 100 --warmup 20 "${way[@]}" \
      --json 2>> "$R/parts.log" | grep '^{' >> "$R/physics_parts.jsonl"
    log "parts_$task rc=${PIPESTATUS[0]}"
  done
done
# Whether MPS starts here at all (a container may not allow its daemon).
mps=$(mps_usable)
log "mps: $mps"
for t in $TASKS; do
  IFS=: read -r task jobs <<< "$t"
  p=$(task_precision "$task")
  [[ " ${TURNS_TASKS-allegro_hand humanoid} " == *" $task "* ]] &&
    bench_into "turns4_$task" 300 --task "$task" --packs auto --precision "$p" \
      --gpu-sharing turns
  [[ "$mps" == mps* ]] || continue
  bench_into "mps4_$task" 300 --task "$task" --packs auto --precision "$p" --gpu-sharing mps
  for m in ${AT_ONCE:-8 16}; do
    bench_into "mps${m}_$task" 300 --task "$task" --packs "$(( (jobs + m - 1) / m ))" \
      --at-once "$m" --precision "$p" --gpu-sharing mps
  done
done
for way in turns4 mps4 ${AT_ONCE:-8 16}; do
  [ "$way" = turns4 ] || [ "$way" = mps4 ] || way="mps$way"
  files=("$R/${way}"_*.json)
  [ ${#files[@]} -gt 0 ] || continue
  python3 -m pipeline.bench.project_files paper_gpu "${files[@]}" \
    > "$R/grid_$way.json" 2>> "$R/grid.log"
  log "grid $way rc=$?"
done
log "done"
