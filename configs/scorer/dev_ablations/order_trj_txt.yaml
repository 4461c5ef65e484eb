# Table 5 (ii) h_it = CrossAttn(h_trj, h_txt), h_itl = CrossAttn(h_img, h_it), on the development data (dev_hs.yaml)
base: ../dev_hs.yaml
model:
  tci: {ordering: trj-txt/img-it}
