# Table 5 (ii) h_it = CrossAttn(h_trj, h_txt), h_itl = CrossAttn(h_img, h_it), on the default-size data (shipped.yaml)
base: ../shipped.yaml
model:
  tci: {ordering: trj-txt/img-it}
