# Table 3 (ii) S4 only
base: default.yaml
model:
  mtf: {use_s4: true, use_transformer: false}
