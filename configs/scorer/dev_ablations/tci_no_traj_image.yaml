# Table 4 (ii) without the trajectory-image cross-attention of Eq. 8, on the development data (dev_hs.yaml)
base: ../dev_hs.yaml
model:
  tci: {traj_image_cross_attention: false}
