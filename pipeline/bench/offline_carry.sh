#!/usr/bin/env bash
# What a GPU machine without a package index lacks to run the GPU scripts (pipeline/bench/
# gpu_*.sh), packed on a machine with one, in folders of at most PART_MB each (for
# transfers with a size limit):
#   bash pipeline/bench/offline_carry.sh [PART_MB]       # default 48; folders .carry1, ...
# Then, on the GPU machine, from the repository root, with every folder copied beside it
# (all at once or over several calls: /tmp keeps what came before):
#   bash .carryN/install.sh .carryN     # for each folder as it arrives; exit 3: parts missing
#   . /tmp/site/env.sh                  # once the last one says "ready"
# Targets Python 3.12 on x86-64 Linux (the GPU image's), with torch, numpy, pandas, pyarrow,
# yaml, typer, rich and matplotlib already there. What it packs, at requirements.lock's
# versions: mujoco, mujoco-warp and warp-lang (without warp's CPU compiler: CUDA only),
# pydantic, pytest, and Ray's core with its dependencies (without its Java jars, its
# dashboard's web client and the libraries the pipeline does not use: RLlib, Serve, Data,
# Tune, Train, AIR). The two large packages travel as xz tarballs split into parts.
set -eu
part_mb=${1:-48}
top=$(git rev-parse --show-toplevel); cd "$top"
cache=.carrycache
for d in .carrycache '.carry*'; do
  grep -qxF "/$d/" .git/info/exclude 2>/dev/null || echo "/$d/" >> .git/info/exclude
done
mkdir -p "$cache/wheels"
P="--only-binary=:all: --python-version 3.12 --implementation cp --platform manylinux_2_28_x86_64
   --platform manylinux_2_27_x86_64 --platform manylinux_2_24_x86_64
   --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64"
pin() {  # NAME -> NAME==VERSION from requirements.lock (NAME alone where it has none)
  local v; v=$(grep -i "^$1==" requirements.lock | head -1 | cut -d= -f3)
  if [ -n "$v" ]; then echo "$1==$v"; else echo "$1"; fi
}
get() { python3 -m pip download -q --no-deps $P -d "$cache/wheels" "$@"; }
small=(mujoco mujoco-core pydantic pydantic-core annotated-types typing-inspection
       mujoco-warp pytest pluggy iniconfig jsonschema jsonschema-specifications referencing
       rpds-py attrs msgpack click filelock protobuf glfw pyopengl absl-py etils)
wanted=()
for name in "${small[@]}" warp-lang ray; do wanted+=("$(pin "$name")"); done
get "${wanted[@]}"

# warp and ray as trimmed trees in xz tarballs
pack_tree() {  # NAME WHEEL EXCLUDES...: $cache/NAME.tar.xz of the wheel's tree, trimmed
  local name=$1 wheel=$2; shift 2
  [ -f "$cache/$name.tar.xz" ] && return 0
  rm -rf "$cache/tree" && mkdir -p "$cache/tree"
  (cd "$cache/tree" && unzip -q "../wheels/$(basename "$wheel")")
  local args=(); for e in "$@"; do args+=(--exclude="$e"); done
  (cd "$cache/tree" && tar cf - "${args[@]}" . | xz -T0 -6 > "../$name.tar.xz")
  rm -rf "$cache/tree"
}
pack_tree warp "$(ls "$cache"/wheels/warp_lang-*.whl | tail -1)" ./warp/bin/warp-clang.so \
  ./warp/examples
pack_tree ray "$(ls "$cache"/wheels/ray-*.whl | tail -1)" ./ray/jars ./ray/rllib \
  ./ray/serve ./ray/data ./ray/tune ./ray/train ./ray/air ./ray/dashboard/client

# fill folders of at most part_mb: archive parts first, then the small wheels
rm -rf .carry[0-9]*
limit=$((part_mb * 1024 * 1024))
folder=0; used=$limit
place() {  # FILE: into the current folder, or a new one when it would not fit
  local size; size=$(stat -c %s "$1")
  if [ $((used + size)) -gt "$limit" ]; then
    folder=$((folder + 1)); used=0; mkdir -p ".carry$folder"
  fi
  cp "$1" ".carry$folder/"; used=$((used + size))
}
for name in warp ray; do
  rm -f "$cache/$name.part."*
  split -b $(((part_mb - 1) * 1024 * 1024)) "$cache/$name.tar.xz" "$cache/$name.part."
  ls "$cache/$name.part."* | wc -l | tr -d ' ' > "$cache/$name.nparts"
  for f in "$cache/$name.part."*; do place "$f"; done
done
for f in "$cache"/wheels/*.whl; do
  case "$(basename "$f")" in warp_lang-*|ray-*) continue ;; esac
  place "$f"
done
for d in .carry[0-9]*; do
  cp "$cache"/*.nparts "$d/"
  cp "$(dirname "$0")/offline_install.sh" "$d/install.sh"
done
du -sh .carry[0-9]*
echo "folders: $(ls -d .carry[0-9]* | tr '\n' ' ')(each: bash .carryN/install.sh .carryN)"
