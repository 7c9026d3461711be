extends: paper_gpu_humanoid_calibrated
description: "paper_gpu_humanoid_calibrated on MuJoCo C"
defaults:
  backend: cpu
