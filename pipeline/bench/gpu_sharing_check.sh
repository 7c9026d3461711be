#!/usr/bin/env bash
# How the packs that share one GPU use it, in about 20 minutes on one GPU machine:
#   bash pipeline/bench/gpu_sharing_check.sh RESULTS_DIR
# Run from the repository root, detached (setsid nohup ... &), with `fleetpipe`, mujoco,
# warp-lang and mujoco-warp importable (pytest for the CUDA checks, check.log, first). Then:
#   1. each task's packs as `--pack auto` plans them (four at once, every job training from
#      its first step), in their processes' usual turns on the card (packs_TASK.json) and
#      then under CUDA's Multi-Process Service, which runs the processes' kernels side by
#      side (`--gpu-sharing mps`, as `fleetpipe sweep --gpu-sharing mps` starts it;
#      mps_TASK.json, whose `gpu_sharing` says whether it started), side by side in one
#      run; skipped, with the reason in progress.log, where MPS does not start here;
#   2. each task's physics alone on MuJoCo Warp (random actions, after 20 untimed steps) at
#      four `--pack auto` packs' world count, as it is and without the CUDA graph's
#      conditional nodes in the solver's loops (physics.jsonl): the floor under a step whose
#      card is busy all the time (ONE_PACK_PHYSICS=1 adds one pack's world count);
#   3. each task's jobs in one pack (one process, one CUDA context: one_TASK.json);
#   4. the grid projected from each way (grid_packs.json, grid_mps.json, grid_one.json).
# PRECISION (default: bfloat16 but ball_balance in TF32, each task's faster precision on an
# H100 on 2026-12-25), STEPS (default 300); PHYSICS=0 skips step 2. RESULTS_DIR/progress.log
# gets a line as each part starts and ends.
set -u
shopt -s nullglob  # a pattern that matches nothing is no file, not itself
R=${1:?usage: gpu_sharing_check.sh RESULTS_DIR}; mkdir -p "$R"
log() { echo "$(date -u +%FT%T) $*" >> "$R/progress.log"; }
. "$(dirname "$0")/gpu_preflight.sh"
begin_results "$R/gpu_util.csv" 5
S=${STEPS:-300}
TASKS="ball_balance:27:105 humanoid:23:90 anymal:23:90 allegro_hand:27:105"  # task:K:jobs
# The CUDA checks first: the graphs (update, forward, pretraining) against kernel by kernel.
log "check start"
timeout 150 python3 -m pytest -q -p no:cacheprovider tests/test_update_graph.py \
  tests/test_pack.py -k "cuda" > "$R/check.log" 2>&1
log "check rc=$?"
B=(bench sweep --config paper --steps "$S" --device cuda --threads "$(nproc)" --backend gpu
   --open-gate)
# Whether MPS starts here at all (a container may not allow its daemon): if not, its benches
# would only repeat the turns' ones.
mps=$(mps_usable)
log "mps: $mps"
for t in $TASKS; do
  IFS=: read -r task k jobs <<< "$t"
  p=$(task_precision "$task")
  bench_into "packs_$task" 240 --task "$task" --packs auto --precision "$p" \
    --gpu-sharing turns
  [[ "$mps" == mps* ]] && bench_into "mps_$task" 240 --task "$task" --packs auto \
    --precision "$p" --gpu-sharing mps
done
log "physics start"
[ "${PHYSICS:-1}" = 0 ] || for t in $TASKS; do
  IFS=: read -r task k jobs <<< "$t"
  # four packs' worlds, as they are and with MuJoCo Warp's solver loops run to their caps
  # without the graph's conditional nodes; one pack's worlds where asked
  runs=("$((4 * k * 100)):{}" "$((4 * k * 100)):{\"graph_conditional\": false}")
  [ "${ONE_PACK_PHYSICS:-0}" = 1 ] && runs+=("$((k * 100)):{}")
  for run in "${runs[@]}"; do
    # the line goes to the file itself: Warp prints its kernel loads on stdout
    timeout 150 python3 -c "import json, sys
from pipeline.bench.fleet import raw_physics_rate
task, worlds, options = sys.argv[1], int(sys.argv[2]), json.loads(sys.argv[3])
line = json.dumps({'task': task, 'worlds': worlds, 'warp_options': options,
                   'robot_steps_per_s': raw_physics_rate(task, worlds, 200, backend='gpu',
                   threads=int(sys.argv[4]), warp_options=options)})
open(sys.argv[5], 'a').write(line + chr(10))" \
      "$task" "${run%%:*}" "${run#*:}" "$(nproc)" "$R/physics.jsonl" \
      >> "$R/physics.log" 2>&1
  done
done
log "physics rc=$?"
for t in $TASKS; do
  IFS=: read -r task k jobs <<< "$t"
  bench_into "one_$task" 300 --task "$task" --packs "$jobs" \
    --precision "$(task_precision "$task")" --gpu-sharing turns
done
for way in packs mps one; do
  python3 -m pipeline.bench.project_files paper_gpu "$R/${way}"_*.json \
    > "$R/grid_$way.json" 2>> "$R/grid.log"
  log "grid $way rc=$?"
done
log "done"
