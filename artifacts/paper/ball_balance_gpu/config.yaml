# The paper's grid (configs/paper.yaml) on one GPU: MuJoCo Warp physics and CUDA learners,
# jobs packed K to a process (`fleetpipe sweep paper_gpu`: --pack auto sizes the packs from
# the GPU's memory; docs/benchmarks.md, "Packed jobs"). Job ids differ from paper.yaml's:
# backend, device and precision are settings (a different physics engine; the learner's
# matmuls in TF32, the GPU default, docs/rules.md#learner-precision). Since the precision
# setting came, these ids differ from those of earlier paper_gpu sweeps, which computed in
# float32 (`precision: float32` here gives those ids and digits back).
extends: paper
description: "The paper grid with GPU physics and learners, jobs packed per GPU"
defaults:
  backend: gpu
  device: cuda
  precision: tf32
