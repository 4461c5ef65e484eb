# Without glimpses (model.glimpse off): the paper's MTF + TCI on the same data and seeds as shipped.yaml
base: ../shipped.yaml
model:
  glimpse: {enabled: false}
