# The paper's grid (configs/paper.yaml) on one GPU: MuJoCo Warp physics and CUDA learners,
# jobs packed K to a process (`fleetpipe sweep paper_gpu`: --pack auto sizes the packs from
# the GPU's memory; docs/benchmarks.md, "Packed jobs"). Job ids differ from paper.yaml's:
# backend and device are settings (float32 on the GPU, a different physics engine).
extends: paper
description: "The paper grid with GPU physics and learners, jobs packed per GPU"
defaults:
  backend: gpu
  device: cuda
