# humanoid's thresholds calibrated at paper scale (configs/paper_humanoid_calibrated.yaml, whose
# header gives the command, the values and the effort each reached) on the engine of
# configs/paper_gpu.yaml: MuJoCo Warp physics, CUDA learners in TF32, jobs packed per GPU.
# The calibration ran on MuJoCo C in float32 (CPU); tests/test_config.py checks that these
# jobs are paper_gpu's with the calibrated policy_params.
#   fleetpipe sweep paper_gpu_humanoid_calibrated --only task=humanoid
extends: paper_humanoid_calibrated
description: "humanoid's calibrated thresholds with GPU physics and learners, packed per GPU"
defaults:
  backend: gpu
  device: cuda
  precision: tf32
