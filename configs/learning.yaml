# The ball_balance quick sweep (configs/quick_ball_balance.yaml) in the learning regime: the robots' BC pretraining
# gets 500 expert pairs instead of the 5000 of rules.md#learner-pretraining, which leaves the
# ball_balance robot policy far below the expert (success 0.15 vs 0.95,
# artifacts/experts/ball_balance.bc_study.md), so that what the humans teach, and so which
# robots they are sent to, changes success and not only effort. The pair count is a learner
# setting: `learner: {pretrain_pairs: N}`.
# Run: fleetpipe sweep configs/learning.yaml
extends: quick_ball_balance
name: learning
description: "Quick sweep with 500 pretraining pairs: the robots must learn from the humans"
defaults:
  learner:
    pretrain_pairs: 500
