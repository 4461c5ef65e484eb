# Table 5 (i) h_it = CrossAttn(h_txt, h_img), h_itl = CrossAttn(h_trj, h_it); an overlay on the full model's config (reranker model-ablations --full, default configs/scorer/shipped.yaml)
model:
  tci: {ordering: txt-img/trj-it}
