# Table 3 (ii) S4 only, on the default-size data (shipped.yaml)
base: ../shipped.yaml
model:
  mtf: {use_s4: true, use_transformer: false}
