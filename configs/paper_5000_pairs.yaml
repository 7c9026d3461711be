# The paper's grid (configs/paper.yaml) with the paper's pretraining on every task: 1000
# gradient steps on 5000 expert pairs (Section 5; rules.md#learner-pretraining). paper.yaml
# gives anymal and allegro_hand 1000 pairs instead (rules.md#departures); at 5000 their
# robot policies are close to the expert alone. 5000 pairs is the learner's default and is
# left out of job ids, so these jobs have the ids paper.yaml's had before its 1000-pair
# override.
# Run: fleetpipe sweep configs/paper_5000_pairs.yaml
extends: paper
name: paper_5000_pairs
description: "The paper's grid with the paper's 5000 pretraining pairs on every task"
overrides:
  - match: {task: [anymal, allegro_hand]}
    set: {learner: {pretrain_pairs: 5000}}
