# The shipped recipe trained twice as long: 16 epochs of the same cosine schedule instead of 8. Why: the shipped
# recipe's validation accuracy was still rising in its last epochs (seed 2 with the workspace channels and the
# training-only paraphrases: 84.3, 83.8, 84.9, 84.7% over epochs 5-8), and no longer schedule had been measured.
#   reranker build-model --config configs/scorer/long.yaml --seeds 2 --runs runs/build-long --ship outputs/candidates/long_s2
base: shipped.yaml
train:
  epochs: 16
