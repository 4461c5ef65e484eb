# Table 5 (i) h_it = CrossAttn(h_txt, h_img), h_itl = CrossAttn(h_trj, h_it), on the development data (dev_hs.yaml)
base: ../dev_hs.yaml
model:
  tci: {ordering: txt-img/trj-it}
