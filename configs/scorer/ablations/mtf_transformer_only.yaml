# Table 3 (iii) transformer only, on the default-size data (shipped.yaml)
base: ../shipped.yaml
model:
  mtf: {use_s4: false, use_transformer: true}
