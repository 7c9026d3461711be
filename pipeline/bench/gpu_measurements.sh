#!/usr/bin/env bash
# The GPU machine's measurement sequence for the packed grid, most decision-relevant first:
#   bash pipeline/bench/gpu_measurements.sh RESULTS_DIR
# Run from the repository root with `fleetpipe` on PATH (mujoco installed; warp-lang and
# mujoco-warp for the Warp steps, which wait up to WAIT_FOR_WARP_S seconds for warp to
# become importable, so that it may be installed while the MuJoCo C steps run). Every step
# writes its JSON (fleetpipe bench sweep --out) as it measures, and one line to
# RESULTS_DIR/progress.log when it ends, so a run cut short keeps what it has.
#   A  ball_balance, a pack of its 105 jobs, MuJoCo C physics, the learner in float32 and in
#      TF32, side by side (the same run: the learner's speed-up from precision);
#   F  the packed learner's update alone (`bench learner --jobs`; beside it the fleet step's
#      robot policy and signals and its new labels): K = 96, 128 at ball_balance's
#      sizes and K = 90 at humanoid's, float32 / TF32 / bfloat16 side by side, with a profile,
#      and K = 128 with tiny networks (the host work and launches alone); first the same from
#      the checkout OLD_CODE, when given (`bash pipeline/bench/old_code.sh 4d0e3f2 DIR`: the
#      update the 2x goal is measured against, with this checkout's learner bench);
#   G  the update replayed as one CUDA graph against kernel by kernel (`bench learner
#      --graphs on,off`, side by side): K = 27, 53, 96, 128 at ball_balance's sizes (float32
#      and TF32; after OLD_CODE's float32 update at K = 96, 128 when OLD_CODE is given, as
#      in F: the 2x goal's baseline) and K = 12, 23, 45 at humanoid's (TF32; pack sizes
#      `--pack auto` plans on an H100), after the
#      CUDA checks that the graph computes what the kernels compute (G_check.log; pytest
#      must be installed); then each task's packs on MuJoCo Warp with the graph, every job
#      training from its first step, four at once as `--pack auto` plans them
#      (G_TASK_gpu; ball_balance's with graphs on and off) and as one pack of all its jobs
#      (G_TASK_gpu_one), and the grid projected from each task's faster shape (G_grid.json);
#   M  G's packs at once (`--packs auto`) of ball_balance and humanoid under CUDA's
#      Multi-Process Service, whose kernels then share the card side by side, not in time
#      slices (`--gpu-sharing mps`; skipped with a log line where it does not start; every
#      other bench's packs take turns);
#   C  humanoid's 90 jobs in one pack on MuJoCo C, TF32;
#   Q  learning quality per precision (`bench precision --task all`, TF32 and bfloat16
#      against float32 and float32's seed spread); QJ: ball_balance's ASA job at paper scale
#      in each precision, two seeds (Warp physics);
#   W  each task's physics alone on MuJoCo Warp at its pack's world count (random actions,
#      after 20 untimed steps), to set against the physics share of its pack's step: Warp's
#      stepping, or the host work around it;
#   D  the four tasks' packs of 96 on MuJoCo Warp, TF32 (the first Warp call compiles);
#   O  each task's packs as `sweep --pack auto` runs them on MuJoCo Warp on this GPU (four
#      at once, 4 threads each, each sized for a whole run's memory: `--packs auto`), every
#      job training from its first step (`--open-gate`: a whole run's training load): one
#      pack's physics and allocation overlap the others' updates.
#   P  as O, each pack's allocation on 2 worker processes (four packs: 4 x (1 + 2) of the 16
#      cores), to set against O in the same run: whether `--pack auto` should use them.
#   C  anymal and allegro_hand packs of 96 on MuJoCo C;
#   B  ball_balance's pack with its allocation on 8 worker processes;
#   T  every task's pack of 96 on both engines side by side and the grid projected from each
#      task's faster one (`bench sweep --task all --backend cpu,gpu`: the benchmarks table);
# ONLY="A F D O" (names as above; C_humanoid etc. for one task) runs just those steps, in
# this order.
# Steps: STEPS (default 400; the steady rate is over the steps after STEPS / 2).
# GPU utilisation and memory are sampled every 5 s into RESULTS_DIR/gpu_util.csv.
set -u
shopt -s nullglob  # a pattern that matches nothing is no file, not itself
R=${1:?usage: gpu_measurements.sh RESULTS_DIR}; mkdir -p "$R"
log() { echo "$(date -u +%FT%T) $*" >> "$R/progress.log"; }
. "$(dirname "$0")/gpu_preflight.sh"
B="bench sweep --config paper --steps ${STEPS:-400} --device cuda --threads $(nproc)"
want() {  # STEP: whether ONLY (empty: every step) names it or its letter
  [ -z "${ONLY:-}" ] || [[ " $ONLY " == *" $1 "* ]] || [[ " $ONLY " == *" ${1%%_*} "* ]]
}
# NAME TIMEOUT_S ARGS...: one measurement, its JSON and log under RESULTS_DIR; its packs
# take turns on the GPU unless SHARING names another way (`--gpu-sharing`)
bench() {
  local name=$1 limit=$2; shift 2
  want "$name" || return 0
  log "$name start"
  timeout "$limit" fleetpipe $B --gpu-sharing "${SHARING:-turns}" "$@" \
    --out "$R/$name.json" > "$R/$name.log" 2>&1
  log "$name rc=$?"
}
begin_results "$R/gpu_util.csv" 5
bench A_ball_balance_cpu 240 --task ball_balance --packs 105 --backend cpu --precision float32,tf32
if want F; then
log "F start"
# OLD_CODE: a checkout of the code before a learner change, timed first, in the same run.
# Each learner twice: at the real sizes, and with networks of width 4 and minibatches of 8,
# whose update is all host work and launches (what the operator count predicts).
if [ -n "${OLD_CODE:-}" ]; then
  (cd "$OLD_CODE" && PYTHONPATH="$OLD_CODE:${PYTHONPATH:-}" timeout 150 python3 -m \
    pipeline.cli bench learner --jobs 96,128 --device cuda --obs 24 --act 3 \
    --precision float32,tf32 --profile --json > "$R/F_learner_bb_old.jsonl" 2> "$R/F_old.log"
   PYTHONPATH="$OLD_CODE:${PYTHONPATH:-}" timeout 60 python3 -m pipeline.cli bench learner \
    --jobs 128 --device cuda --obs 24 --act 3 --precision float32 --hidden 4 --batch 8 \
    --goal-every 3 --profile --json > "$R/F_learner_host_old.jsonl" 2>> "$R/F_old.log")
fi
timeout 200 fleetpipe bench learner --jobs 96,128 --device cuda --obs 24 --act 3 \
  --precision float32,tf32,bfloat16 --profile --json > "$R/F_learner_bb.jsonl" 2> "$R/F.log"
timeout 60 fleetpipe bench learner --jobs 128 --device cuda --obs 24 --act 3 \
  --precision float32 --hidden 4 --batch 8 --goal-every 3 --profile --json \
  > "$R/F_learner_host.jsonl" 2>> "$R/F.log"
timeout 120 fleetpipe bench learner --jobs 90 --device cuda --obs 108 --act 21 \
  --precision float32,tf32,bfloat16 --profile --json > "$R/F_learner_humanoid.jsonl" 2>> "$R/F.log"
log "F rc=$?"
fi
if want G; then
log "G start"
timeout 180 python3 -m pytest -q -p no:cacheprovider tests/test_update_graph.py \
  tests/test_pack.py -k "cuda" > "$R/G_check.log" 2>&1
log "G check rc=$?"
# The 2x goal's baseline, the float32 update of OLD_CODE (as in F), first, in the same run.
if [ -n "${OLD_CODE:-}" ]; then
  (cd "$OLD_CODE" && PYTHONPATH="$OLD_CODE:${PYTHONPATH:-}" timeout 150 python3 -m \
    pipeline.cli bench learner --jobs 96,128 --device cuda --obs 24 --act 3 \
    --precision float32 --json > "$R/G_learner_bb_old.jsonl" 2> "$R/G_old.log")
fi
timeout 240 fleetpipe bench learner --jobs 27,53,96,128 --device cuda --obs 24 --act 3 \
  --precision float32,tf32 --graphs on,off --json > "$R/G_learner_bb.jsonl" 2> "$R/G.log"
timeout 150 fleetpipe bench learner --jobs 12,23,45 --device cuda --obs 108 --act 21 \
  --precision tf32 --graphs on,off --json > "$R/G_learner_humanoid.jsonl" 2>> "$R/G.log"
# bfloat16 with the graph: once the update is bound by the card's arithmetic, 16-bit
# activations halve its memory traffic as well as its matmuls' time.
timeout 120 fleetpipe bench learner --jobs 27,96,128 --device cuda --obs 24 --act 3 \
  --precision bfloat16 --graphs on --json > "$R/G_learner_bb_bf16.jsonl" 2>> "$R/G.log"
timeout 100 fleetpipe bench learner --jobs 12,23,90 --device cuda --obs 108 --act 21 \
  --precision bfloat16 --graphs on --json > "$R/G_learner_humanoid_bf16.jsonl" 2>> "$R/G.log"
log "G learner rc=$?"
fi
# G, packs: each task's packs with the update as a graph, every job training from its first
# step (a whole run's load): as `--pack auto` plans them (four at once), and all of a task's
# jobs in one pack (one process: no time slicing of the card between processes; a whole
# run's memory fits an H100 since each replay observation is stored once); ball_balance's
# also without the graph.
for t in ball_balance:105 humanoid:90 anymal:90 allegro_hand:105; do
  task=${t%%:*}
  side=(); [ "$task" = ball_balance ] && side=(--graphs on,off)
  bench "G_${task}_gpu" 400 --task "$task" --packs auto --backend gpu --precision tf32 \
    --open-gate "${side[@]}"
  bench "G_${task}_gpu_one" 400 --task "$task" --packs "${t##*:}" --backend gpu \
    --precision tf32 --open-gate
done
if want G; then  # the grid from every G pack measured, each task's fastest shape
  python3 -m pipeline.bench.project_files paper_gpu "$R"/G_*_gpu*.json > "$R/G_grid.json" \
    2>> "$R/G.log"
  log "G grid rc=$?"
fi
# M: G's packs at once of ball_balance and humanoid under CUDA's Multi-Process Service (their
# kernels side by side on the card, not in time slices), against G_TASK_gpu.
if want M; then
  mps=$(mps_usable)
  log "mps: $mps"
  [[ "$mps" == mps* ]] && for task in ball_balance humanoid; do
    SHARING=mps bench "M_${task}_gpu" 400 --task "$task" --packs auto --backend gpu \
      --precision tf32 --open-gate
  done
fi
bench C_humanoid_cpu 240 --task humanoid --packs 90 --backend cpu --precision tf32
# Q: learning quality in TF32 and bfloat16 against float32, every task (`bench precision`:
# held-out BC loss, uncertainty and risk beside float32's seed spread); QJ: ball_balance's
# ASA job at paper scale in each precision, two seeds.
if want Q; then
  log "Q start"
  timeout 560 fleetpipe bench precision --task all --device cuda --precision tf32,bfloat16 \
    --seeds 0,1 --json > "$R/Q_precision.jsonl" 2> "$R/Q.log"
  log "Q rc=$?"
fi
if want QJ; then
  log "QJ start"
  timeout 580 fleetpipe bench precision --task ball_balance --device cuda \
    --precision tf32,bfloat16 --seeds 0,1 --updates 0 --job-steps 10000 --backend gpu \
    --json > "$R/QJ_precision_jobs.jsonl" 2> "$R/QJ.log"
  log "QJ rc=$?"
fi
{ want W || want D || want O || want P; } && for _ in $(seq 1 $(( ${WAIT_FOR_WARP_S:-0} / 5 ))); do
  python3 -c "import warp" 2>/dev/null && break; sleep 5
done
if want W; then
log "W start"
for t in ball_balance:10500 humanoid:9000 anymal:9000 allegro_hand:10500; do
  timeout 200 python3 -c "import json, sys
from pipeline.bench.fleet import raw_physics_rate
task, worlds = sys.argv[1], int(sys.argv[2])
print(json.dumps({'task': task, 'worlds': worlds, 'robot_steps_per_s':
                  raw_physics_rate(task, worlds, 200, backend='gpu', threads=int(sys.argv[3]))}))" \
    "${t%%:*}" "${t##*:}" "$(nproc)" >> "$R/W_raw_physics.jsonl" 2>> "$R/W.log"
done
log "W rc=$?"
fi
for t in humanoid ball_balance anymal allegro_hand; do
  bench "D_${t}_gpu" 300 --task $t --packs 96 --backend gpu --precision tf32
done
# O: the packs `sweep --pack auto` runs on MuJoCo Warp on this GPU (`bench sweep --packs
# auto`: each task's packs sized for a whole run's memory, four at once, each a quarter of
# the threads; their rates summed, the projection in as many rounds as the plan takes)
for t in ball_balance humanoid anymal allegro_hand; do
  bench "O_${t}_gpu" 300 --task "$t" --packs auto --backend gpu --precision tf32 --open-gate
done
for t in ball_balance humanoid anymal allegro_hand; do
  bench "P_${t}_gpu" 300 --task "$t" --packs auto --backend gpu --precision tf32 \
    --allocation-workers 2
done
for t in anymal allegro_hand; do
  bench "C_${t}_cpu" 240 --task $t --packs 96 --backend cpu --precision tf32
done
bench B_ball_balance_cpu_alloc8 150 --task ball_balance --packs 105 --backend cpu --precision tf32 \
  --allocation-workers 8
bench T_all_tasks_both_engines 1200 --task all --packs 96 --backend cpu,gpu --precision tf32
log "done"
