# Table 3 (iv) neither S4 nor transformer, a fully connected layer
base: default.yaml
model:
  mtf: {use_s4: false, use_transformer: false}
