# Table 4 (ii) without the trajectory-image cross-attention of Eq. 8, on the default-size data (shipped.yaml)
base: ../shipped.yaml
model:
  tci: {traj_image_cross_attention: false}
