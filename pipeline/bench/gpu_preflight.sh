# Sourced by the GPU scripts before any step (after they define `log`). start_gpu_sampler FILE
# SECONDS appends the GPU's utilisation and memory to FILE every SECONDS until the script
# exits. stop_without_job_files
# logs the files every job reads (the four experts, the shipped network vectors) that are not
# where the code looks and exits 2, so that a run on a machine whose copy lacks them stops at
# once instead of failing each step after its setup. begin_results FILE SECONDS: the three
# at the start of a results folder (the sampler into FILE, the check, the commit and card
# in the log). task_precision, bench_into and mps_usable: below.
# A `fleetpipe` launcher that runs the app when imported (no `__main__` guard) makes every
# process that `bench sweep --at-once` spawns run the command again (multiprocessing
# re-imports the main script in a spawned child), and the packs die without a result. Where
# the `fleetpipe` on PATH is such a script, or there is none, these scripts call
# `python3 -m pipeline.cli` (from the repository root) through a launcher of their own.
use_guarded_launcher() {
  local found
  found=$(command -v fleetpipe 2>/dev/null || true)
  if [ -n "$found" ] && { ! [ -f "$found" ] || grep -q "__main__" "$found" 2>/dev/null; }; then
    return 0
  fi
  local dir
  dir=$(mktemp -d)
  printf '#!/bin/sh\nexec python3 -m pipeline.cli "$@"\n' > "$dir/fleetpipe"
  chmod +x "$dir/fleetpipe"
  export PATH="$dir:$PATH"
}
use_guarded_launcher

missing_job_files() {
  python3 -c "
from tasks.paths import ARTIFACTS
need = [ARTIFACTS / 'experts' / f'{t}.pt' for t in ('ball_balance', 'humanoid', 'anymal', 'allegro_hand')]
need += [ARTIFACTS / 'networks' / f'{n}.json' for n in ('ookla', '5g')]
print(' '.join(str(f) for f in need if not f.is_file()))" 2>&1
}

stop_without_job_files() {
  local missing
  missing=$(missing_job_files)
  if [ -n "$missing" ]; then log "missing before any step: $missing"; exit 2; fi
}

begin_results() {
  start_gpu_sampler "$1" "$2"
  stop_without_job_files
  log "commit ${COMMIT:-$(git rev-parse --short HEAD 2>/dev/null || echo unknown)};" \
    "$(nvidia-smi --query-gpu=name --format=csv,noheader)"
}

start_gpu_sampler() {
  ( while true; do nvidia-smi --query-gpu=timestamp,utilization.gpu,memory.used \
      --format=csv,noheader >> "$1"; sleep "$2"; done ) &
  sampler=$!
  trap 'kill $sampler 2>/dev/null' EXIT
}

# task_precision TASK: $PRECISION where set, else the task's faster precision on an H100 on
# 2026-12-25 (bfloat16, but TF32 for ball_balance).
task_precision() {
  if [ -n "${PRECISION:-}" ]; then echo "$PRECISION"
  elif [ "$1" = ball_balance ]; then echo tf32; else echo bfloat16; fi
}

# bench_into NAME TIMEOUT_S ARGS...: `fleetpipe` with the script's array B (a bench sweep's
# common arguments) and ARGS, its JSON in $R/NAME.json and its output in $R/NAME.log.
bench_into() {
  local name=$1 limit=$2; shift 2
  log "$name start"
  timeout "$limit" fleetpipe "${B[@]}" "$@" --out "$R/$name.json" > "$R/$name.log" 2>&1
  log "$name rc=$?"
}

# mps_usable: "mps " where CUDA's Multi-Process Service starts here, as `--gpu-sharing mps`
# starts it (a container may not allow its daemon), else "turns WHY".
mps_usable() {
  timeout 120 python3 -c "from pipeline.run.gpu_sharing import GpuSharing
with GpuSharing('mps') as s:
    print(s.used, s.why)" 2>&1 | tail -1
}
