# Table 3 (iii) transformer only, on the development data (dev_hs.yaml)
base: ../dev_hs.yaml
model:
  mtf: {use_s4: false, use_transformer: true}
