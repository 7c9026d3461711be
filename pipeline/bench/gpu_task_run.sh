#!/usr/bin/env bash
# One whole task of the paper's grid on the GPU machine, for real, beside its projection:
#   bash pipeline/bench/gpu_task_run.sh TASK RESULTS_DIR [SWEEP_ARGS...]
# Run from the repository root with `fleetpipe` (and ray) importable. It first projects the
# task's wall time from short measured packs of all its jobs (`bench sweep`, the config's
# precision), then runs `fleetpipe sweep CONFIG --only
# task=TASK` (packs chosen by --pack auto) into RESULTS_DIR/sweep and records its wall
# time. The projection's packs are those `--pack auto` plans on this GPU (`bench sweep
# --packs auto`): sized for a whole run's memory, M at once (packing.AUTO_PACKS_PER_GPU: 4
# on MuJoCo Warp, 2 on MuJoCo C), each with 1/M of the threads. Everything lands in RESULTS_DIR as it comes: projection.json, sweep.log, one
# `fleetpipe status` snapshot a minute (status.log), wall.txt at the end, so a run cut short
# still says how far it got; rerunning the same command resumes the sweep (finished jobs
# are kept). Start it detached (setsid nohup ... &) where a session may end before the run.
# PROJECT_STEPS: steps of the projection's pack (default 300; 0 skips the projection).
# OPEN_GATE (default 1): the projection's jobs train from their first step (`bench sweep
# --open-gate`: a whole run's training load, which a short bench's first steps lack; an
# upper estimate), 0: they pass the learner gate as in a run.
# WARM (default 1): first a 2-step pack on Warp, which compiles its kernels (0 skips it).
# CONFIG: the sweep (default paper_gpu; paper_gpu_humanoid_calibrated: humanoid's calibrated
# thresholds on the same engine).
# BACKEND: the physics engine, gpu (MuJoCo Warp, the config's) or cpu (MuJoCo C on the
# machine's cores, through a config that extends CONFIG with backend: cpu, written into
# RESULTS_DIR), or auto: project on Warp first and fall back to MuJoCo C when Warp's
# projection fails or is slower than C_MINUTES (default 16.5, humanoid on MuJoCo C on the
# H200, 2026-12-21).
set -u
task=${1:?usage: gpu_task_run.sh TASK RESULTS_DIR [SWEEP_ARGS...]}
R=${2:?usage: gpu_task_run.sh TASK RESULTS_DIR [SWEEP_ARGS...]}
shift 2
mkdir -p "$R"
log() { echo "$(date -u +%FT%T) $*" >> "$R/progress.log"; }
C=${CONFIG:-paper_gpu}
. "$(dirname "$0")/gpu_preflight.sh"
stop_without_job_files
backend=${BACKEND:-gpu}
# The sweep config on MuJoCo C: CONFIG with backend: cpu. It also counts the task's jobs
# (the same jobs), which a config on Warp cannot where warp is not installed.
mujoco_c="$R/$(basename "${C%.yaml}")_mujoco_c.yaml"
printf 'extends: %s\ndescription: "%s on MuJoCo C"\ndefaults:\n  backend: cpu\n' \
  "$C" "$C" > "$mujoco_c"
on_mujoco_c() { C=$mujoco_c; }
project() {  # BACKEND: a short measured pack of all the task's jobs -> projection.json
  log "projection on $1 start"
  local gate=()
  [ "${OPEN_GATE:-1}" = 1 ] && gate=(--open-gate)
  timeout 400 fleetpipe bench sweep --config "$C" --task "$task" --packs auto \
    --steps "${PROJECT_STEPS:-300}" --device cuda --backend "$1" --threads "$(nproc)" \
    "${gate[@]}" --out "$R/projection_$1.json" > "$R/projection_$1.log" 2>&1
  local rc=$?
  log "projection on $1 rc=$rc"
  [ $rc = 0 ] && cp "$R/projection_$1.json" "$R/projection.json"
  return $rc
}
projected_minutes() {  # minutes in projection_BACKEND.json, or 999 when it has none
  python3 -c "
import json, sys
r = json.load(open(sys.argv[1]))
p = r.get('projection') or next(iter(r.get('projection_by_precision', {}).values()), None)
print(p['wall_s'] / 60 if p else 999)" "$R/projection_$1.json" 2>/dev/null || echo 999
}
jobs=$(fleetpipe sweep "$mujoco_c" --only "task=$task" --dry-run 2>/dev/null | grep -m1 -oE '^[0-9]+ jobs' | awk '{print $1}')
if [ -z "$jobs" ]; then log "no job count from: fleetpipe sweep $C --only task=$task --dry-run"; exit 2; fi
log "$C, task $task: $jobs jobs; commit ${COMMIT:-$(git rev-parse --short HEAD 2>/dev/null || echo unknown)};" \
  "$(nvidia-smi --query-gpu=name --format=csv,noheader 2>/dev/null)"
# Warp compiles its kernels on their first use on a machine (about a minute a task): a
# 2-step pack first, so that the projection's setup and the sweep's are both warm.
if [ "$backend" != cpu ] && [ "${WARM:-1}" = 1 ]; then
  log "warm-up start"
  timeout 300 fleetpipe bench sweep --config "$C" --task "$task" --packs 1 --steps 2 \
    --device cuda --backend gpu --threads "$(nproc)" > "$R/warm_up.log" 2>&1
  log "warm-up rc=$?"
fi
if [ "$backend" = auto ]; then
  if project gpu && python3 -c "import sys; sys.exit(float(sys.argv[1]) > float(sys.argv[2]))" \
      "$(projected_minutes gpu)" "${C_MINUTES:-16.5}"; then
    backend=gpu
  else
    backend=cpu; on_mujoco_c; project cpu
  fi
  log "engine: $backend"
elif [ "$backend" = cpu ]; then
  on_mujoco_c
  [ "${PROJECT_STEPS:-300}" != 0 ] && project cpu
elif [ "${PROJECT_STEPS:-300}" != 0 ]; then
  project gpu
fi
( while true; do fleetpipe status "$R/sweep" >> "$R/status.log" 2>&1; sleep 60; done ) &
poller=$!
trap 'kill $poller 2>/dev/null' EXIT
log "sweep start"
start=$(date +%s)
fleetpipe sweep "$C" --only "task=$task" --out "$R/sweep" --no-tracking "$@" \
  > "$R/sweep.log" 2>&1
rc=$?
echo "$(( $(date +%s) - start )) s, rc $rc" > "$R/wall.txt"
log "sweep rc=$rc wall $(cat "$R/wall.txt")"
fleetpipe status "$R/sweep" >> "$R/status.log" 2>&1
