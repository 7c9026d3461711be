"""The names of the learner's precisions, apart from torch so that the job spec's checks
(`workers.job_spec`) and the learner's settings (`workers.learner_config`) share them
without importing each other (docs/rules.md#learner-precision).

float32; tf32 (float32 storage, TF32 tensor-core matmuls, CUDA only: the switch is the
process's, so a pack never mixes precisions); bfloat16 (autocast-like); auto, the device's
default: tf32 on CUDA, float32 on the CPU (every CPU, so CPU digits stay float32's).
"""

PRECISIONS: tuple[str, ...] = ("auto", "float32", "tf32", "bfloat16")
