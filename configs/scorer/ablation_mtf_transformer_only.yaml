# Table 3 (iii) transformer only
base: default.yaml
model:
  mtf: {use_s4: false, use_transformer: true}
