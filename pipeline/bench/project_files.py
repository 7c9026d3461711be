"""The grid's projection from `fleetpipe bench sweep --out` files (the GPU scripts' last step):
  python3 -m pipeline.bench.project_files CONFIG FILE...
prints `pipeline.bench.sweep.project(CONFIG, ...)` over every pack the files measured, each
task's fastest shape counting, sized for the free GPU memory the first file recorded (no
files: every task unmeasured)."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from pipeline.bench.sweep import project


def project_files(config: str, paths: list[Path]) -> dict[str, Any]:
    """The projection of `config` from the packs measured in `paths` (bench sweep JSON)."""
    measured: dict[str, list[dict[str, Any]]] = {}
    free = None
    for path in paths:
        result = json.loads(Path(path).read_text())
        free = free or result.get("gpu_free_bytes")
        for task, entry in result["by_task"].items():
            measured.setdefault(task, []).extend(entry["packs"])
    return project(config, measured, gpu_free_bytes=free)


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit("usage: python3 -m pipeline.bench.project_files CONFIG FILE...")
    print(json.dumps(project_files(sys.argv[1], [Path(p) for p in sys.argv[2:]]), indent=1))
