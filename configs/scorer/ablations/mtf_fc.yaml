# Table 3 (iv) neither S4 nor transformer, a fully connected layer, on the default-size data (shipped.yaml)
base: ../shipped.yaml
model:
  mtf: {use_s4: false, use_transformer: false}
