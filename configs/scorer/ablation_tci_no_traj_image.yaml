# Table 4 (ii) without the trajectory-image cross-attention of Eq. 8
base: default.yaml
model:
  tci: {traj_image_cross_attention: false}
