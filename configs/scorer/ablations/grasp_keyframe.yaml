# The glimpse and the attribute heads at the first closed waypoint (model.glimpse.keyframes: grasp) instead of
# where the closed gripper acts (contact: the grasp, or the middle of a push's lowest stretch; a push closes its
# fingers in the air, 12 cm above the table): the same data and seed; an overlay on the full model's config.
model:
  glimpse: {keyframes: [grasp, release, end]}
  attributes: {keyframe: grasp}
