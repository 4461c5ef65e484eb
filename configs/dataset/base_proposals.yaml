# The shipped LeRobot base policy's own proposals (reranker/lerobot_data/checkpoints/diffusion_pickup, target-first:
# it proposes for every object of the scene in turn), executed in MuJoCo and labelled by what they picked up, as
# extra training samples for the scorer (reranker/dataset/proposals.py). Pick-up scenes with the training split's
# templates and objects, seeds disjoint from the LeRobot evaluation's and the demonstrations'.
# reranker generate-proposals --config configs/dataset/base_proposals.yaml --out data/base_proposals
scenes: 300
candidates_per_scene: 16
instructions_per_scene: 2  # the scene's own pick-up instruction and one for another object
denoising_steps: 10  # the base's own (the shipped scorer's data); the plugin samples with 2 (reranker_source.json)
other_family_instructions: 1  # and one of another verb (pick-and-place, move near, push) on a picked object
base_seed: 20261218
template_groups: [A]
heldout_objects: [7up can, blue block]
same_category_share: 0.6
workers: 2
