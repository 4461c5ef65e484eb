# Table 4 (ii) without the trajectory-image cross-attention of Eq. 8; an overlay on the full model's config (reranker model-ablations --full, default configs/scorer/shipped.yaml)
model:
  tci: {traj_image_cross_attention: false}
