# More of the shipped LeRobot base policy's own proposals (configs/dataset/base_proposals.yaml), half of them at a
# later decision: after one proposal for another object than the instruction's was executed from the reset, the
# state from which the reranked policy decides again after a wrong first pick (in the LeRobot benchmark the
# scorer trained on reset states alone chose a proposal for another object in 10 of the 11 later decisions it
# executed, against 7 of 60 first decisions: bench_lerobot.py --decisions). Other scene seeds than
# base_proposals.yaml's.
# reranker generate-proposals --config configs/dataset/base_proposals_later.yaml --out data/base_proposals_later
scenes: 300
candidates_per_scene: 16
instructions_per_scene: 2
other_family_instructions: 1
denoising_steps: 10  # the base's own (the shipped scorer's data); the plugin samples with 2 (reranker_source.json)
later_decision_share: 0.5
base_seed: 20261219
template_groups: [A]
heldout_objects: [7up can, blue block]
same_category_share: 0.6
workers: 2
