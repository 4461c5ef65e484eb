# Table 5 (i) h_it = CrossAttn(h_txt, h_img), h_itl = CrossAttn(h_trj, h_it), on the default-size data (shipped.yaml)
base: ../shipped.yaml
model:
  tci: {ordering: txt-img/trj-it}
