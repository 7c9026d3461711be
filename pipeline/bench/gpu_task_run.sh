#!/usr/bin/env bash
# One whole task of the paper's grid on the GPU machine, for real, beside its projection:
#   bash pipeline/bench/gpu_task_run.sh TASK RESULTS_DIR [SWEEP_ARGS...]
# Run from the repository root with `fleetpipe` (and ray) importable. It first projects the
# task's wall time from a short measured pack of all its jobs (`bench sweep`, K = the
# task's job count, the config's precision), then runs `fleetpipe sweep CONFIG --only
# task=TASK` (packs chosen by --pack auto) into RESULTS_DIR/sweep and records its wall
# time. Everything lands in RESULTS_DIR as it comes: projection.json, sweep.log, one
# `fleetpipe status` snapshot a minute (status.log), wall.txt at the end, so a run cut short
# still says how far it got; rerunning the same command resumes the sweep (finished jobs
# are kept). Start it detached (setsid nohup ... &) where a session may end before the run.
# PROJECT_STEPS: steps of the projection's pack (default 300; 0 skips the projection).
# CONFIG: the sweep (default paper_gpu; paper_gpu_humanoid_calibrated: humanoid's calibrated
# thresholds on the same engine).
set -u
task=${1:?usage: gpu_task_run.sh TASK RESULTS_DIR [SWEEP_ARGS...]}
R=${2:?usage: gpu_task_run.sh TASK RESULTS_DIR [SWEEP_ARGS...]}
shift 2
mkdir -p "$R"
log() { echo "$(date -u +%FT%T) $*" >> "$R/progress.log"; }
C=${CONFIG:-paper_gpu}
. "$(dirname "$0")/gpu_preflight.sh"
stop_without_job_files
jobs=$(fleetpipe sweep "$C" --only "task=$task" --dry-run 2>/dev/null | head -1 | awk '{print $1}')
log "$C, task $task: $jobs jobs; commit ${COMMIT:-$(git rev-parse --short HEAD 2>/dev/null || echo unknown)};" \
  "$(nvidia-smi --query-gpu=name --format=csv,noheader 2>/dev/null)"
if [ "${PROJECT_STEPS:-300}" != 0 ]; then
  log "projection start"
  timeout 400 fleetpipe bench sweep --config "$C" --task "$task" --packs "$jobs" \
    --steps "${PROJECT_STEPS:-300}" --device cuda --backend gpu --threads "$(nproc)" \
    --out "$R/projection.json" > "$R/projection.log" 2>&1
  log "projection rc=$?"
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
