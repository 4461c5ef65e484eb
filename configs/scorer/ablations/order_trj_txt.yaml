# Table 5 (ii) h_it = CrossAttn(h_trj, h_txt), h_itl = CrossAttn(h_img, h_it); an overlay on the full model's config (reranker model-ablations --full, default configs/scorer/shipped.yaml)
model:
  tci: {ordering: trj-txt/img-it}
