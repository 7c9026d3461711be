# Sourced by the GPU scripts before any step: prints the files every job reads (the four
# experts, the shipped network vectors) that are not where the code looks, so that a run on
# a machine whose copy lacks them stops at once instead of failing each step after its setup.
missing_job_files() {
  python3 -c "
from tasks.paths import ARTIFACTS
need = [ARTIFACTS / 'experts' / f'{t}.pt' for t in ('ball_balance', 'humanoid', 'anymal', 'allegro_hand')]
need += [ARTIFACTS / 'networks' / f'{n}.json' for n in ('ookla', '5g')]
print(' '.join(str(f) for f in need if not f.is_file()))" 2>&1
}
