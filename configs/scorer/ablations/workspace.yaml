# With the workspace channels (model.mtf.workspace: per waypoint, the depth below the table top and the distance
# beyond the arm's reach, as two more MTF input channels; not in the paper, not shipped). The same as
# configs/scorer/workspace.yaml, which build-model trains.
model:
  mtf:
    workspace: {enabled: true}
