#!/usr/bin/env bash
# The code of an older commit with this checkout's learner bench, for gpu_measurements.sh's
# OLD_CODE (its update timed first, in the same run as today's):
#   bash pipeline/bench/old_code.sh REV DIR     # e.g. 4d0e3f2 .carry-old
# DIR gets REV's pipeline, workers, tasks, configs and pyproject.toml, then this checkout's
# pipeline/bench/learner.py, pipeline/bench/options.py and pipeline/commands/bench_learner.py
# (the bench reads an older learner through the arguments it has).
set -eu
rev=${1:?usage: old_code.sh REV DIR}; dir=${2:?usage: old_code.sh REV DIR}
top=$(git rev-parse --show-toplevel); cd "$top"
rm -rf "$dir"; mkdir -p "$dir"
git archive "$rev" pipeline workers tasks configs pyproject.toml | tar x -C "$dir"
for f in pipeline/bench/learner.py pipeline/bench/options.py pipeline/commands/bench_learner.py; do
  cp "$f" "$dir/$f"
done
case "$dir" in /*) ;; *) name="/${dir#./}/"
  grep -qxF "$name" .git/info/exclude 2>/dev/null || echo "$name" >> .git/info/exclude ;; esac
du -sh "$dir"
