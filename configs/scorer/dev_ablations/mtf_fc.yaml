# Table 3 (iv) neither S4 nor transformer, a fully connected layer, on the development data (dev_hs.yaml)
base: ../dev_hs.yaml
model:
  mtf: {use_s4: false, use_transformer: false}
