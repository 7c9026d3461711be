#!/usr/bin/env bash
# On a GPU machine without a package index, from the repository root:
#   bash install.sh FOLDER...    (folders made by offline_carry.sh, as they arrive)
# Stages them in /tmp/stage; once every part of the warp and ray tarballs is there, unpacks
# them and installs the wheels into /tmp/site, and writes /tmp/site/env.sh (PYTHONPATH with
# /tmp/site and this checkout, `fleetpipe` on PATH). Exit 0: ready; 3: parts still to come;
# 1: the install failed. (OFFLINE_STAGE, OFFLINE_SITE: other folders than /tmp's.)
set -u
stage=${OFFLINE_STAGE:-/tmp/stage} site=${OFFLINE_SITE:-/tmp/site}
mkdir -p "$stage" "$site"
for d in "$@"; do [ -d "$d" ] && cp -n "$d"/* "$stage/" 2>/dev/null; done
for name in warp ray; do
  need=$(cat "$stage/$name.nparts" 2>/dev/null || echo 1)
  have=$(ls "$stage/$name.part."* 2>/dev/null | wc -l)
  if [ "$have" -lt "$need" ]; then echo "$name: $have of $need parts here"; exit 3; fi
done
if [ ! -f "$site/.installed" ]; then
  python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade \
    --target "$site" "$stage"/*.whl > "$stage/pip.log" 2>&1 || {
      echo "pip install failed: $stage/pip.log"; exit 1; }
  for name in warp ray; do  # after pip: its --upgrade would replace what these hold
    cat "$stage/$name.part."* | xz -d | tar x -C "$site" || { echo "$name unpack failed"; exit 1; }
  done
  touch "$site/.installed"
fi
echo "export PYTHONPATH=$site:$(pwd)\${PYTHONPATH:+:\$PYTHONPATH} PYTHONUNBUFFERED=1" \
     "PATH=$site/bin:\$PATH" > "$site/env.sh"
mkdir -p "$site/bin"
printf '#!/bin/sh\nexec python3 -m pipeline.cli "$@"\n' > "$site/bin/fleetpipe"
chmod +x "$site/bin/fleetpipe"
. "$site/env.sh"
python3 -c "import mujoco, warp, mujoco_warp, ray, pydantic, pytest
print('mujoco', mujoco.__version__, 'warp', warp.config.version, 'ray', ray.__version__)" \
  || { echo "an import failed"; exit 1; }
echo "ready: . $site/env.sh"
