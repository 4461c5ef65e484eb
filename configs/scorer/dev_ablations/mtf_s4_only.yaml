# Table 3 (ii) S4 only, on the development data (dev_hs.yaml)
base: ../dev_hs.yaml
model:
  mtf: {use_s4: true, use_transformer: false}
